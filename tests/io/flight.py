"""A tiny synthetic "flight" for replay tests: two green targets drift apart in the view until
the left one leaves it; HSV evidence and the real neural controller decide, the recorder logs."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from companion.controller import ControllerConfig, NeuralController
from companion.evidence import create_stage
from companion.recorder import FlightRecorder, RecorderConfig, channels
from companion.recorder.channels import config_message, control_step_message, telemetry_message
from companion.types import Frame

W, H = 256, 144
EVIDENCE = {"kind": "hsv", "hue_ranges_deg": [[90, 150]]}
CONTROLLER = {"hfov_deg": 90.0, "noise_seed": 7}  # seeded state noise: replay reproduces it
N_STEPS = 60
DT_S = 0.1
T0_S = 5000.0


def flight_frame(i: int) -> Frame:
    image = np.full((H, W, 3), 90, np.uint8)
    spread = 20 + 3 * i  # px off centre
    cv2.circle(image, (W // 2 - spread, H // 2), 10, (40, 200, 40), -1)
    cv2.circle(image, (W // 2 + spread - 4, H // 2), 11, (40, 200, 40), -1)
    return Frame(i, T0_S + i * DT_S, image)


def fly_and_record(path: Path, *, tamper_direction: bool = False,
                   image_max_width_px: int = 256) -> list[int]:
    """Run the loop and record it; returns the update indices that committed."""
    stage = create_stage(EVIDENCE)
    controller = NeuralController.from_config(ControllerConfig.model_validate(CONTROLLER))
    rec = FlightRecorder.open(
        path, RecorderConfig(jpeg_quality=95, image_max_width_px=image_max_width_px)
    )
    rec.log(channels.CONFIG, T0_S, config_message({"evidence": EVIDENCE, "controller": CONTROLLER}))
    committed = []
    for i in range(N_STEPS):
        frame = flight_frame(i)
        out = controller.update(stage.process(frame), DT_S)
        rec.log_image(channels.IMAGE, frame.t_capture_s, frame.image_bgr, seq=frame.seq,
                      t_capture_s=frame.t_capture_s)
        msg = control_step_message(frame.seq, DT_S, out, t_capture_s=frame.t_capture_s)
        if out.committed_now:
            committed.append(i)
            if tamper_direction and msg["direction_body"] is not None:
                f, r, d = msg["direction_body"]
                msg["direction_body"] = [f, -r, d]
        rec.log(channels.CONTROL_STEP, frame.t_capture_s, msg)
        rec.log(channels.TELEMETRY, frame.t_capture_s,
                telemetry_message((0.5 * i, 0.1 * i, -3.0), (1.0, 0.0, 0.0), 3.0 * i, "OFFBOARD"))
        rec.log_array(channels.EVIDENCE, frame.t_capture_s, stage.process(frame))
        rec.log_array(channels.ACTIVITY, frame.t_capture_s,
                      controller.state.reshape(36, 64).astype(np.float32), encoding="raw")
    rec.close()
    assert rec.stats().dropped == 0
    return committed
