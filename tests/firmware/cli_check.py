"""`companion arm && companion takeoff` (the CLI, through the control socket of a `companion run`
service) against real firmware, N rounds, each followed by `companion land`; the follow-mode SITL
(``python -m sitl --follow``) is the camera. From the project root, with the venv's bin first on
PATH::

    PATH=$PWD/.venv/bin:$PATH PYTHONPATH=. python -m tests.firmware.cli_check px4 10

Output and the service log go to /tmp/companion-cli-check-KIND/.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
from pathlib import Path

from companion.missions.firmware import FirmwareRequest, find_firmware, firmware_process


def _sh(command: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(command, shell=True, capture_output=True, text=True)


def _armed(cfg: Path) -> bool | None:
    status = _sh(f"companion status -c {cfg} --json")
    try:
        return bool(json.loads(status.stdout.strip().splitlines()[-1])["link"]["armed"])
    except (IndexError, KeyError, json.JSONDecodeError):
        return None


async def main(kind: str, rounds: int) -> None:
    location = find_firmware(kind)  # type: ignore[arg-type]
    if location is None:
        raise SystemExit(f"no {kind} firmware found")
    out = Path(f"/tmp/companion-cli-check-{kind}")
    out.mkdir(parents=True, exist_ok=True)
    sock = out / "control.sock"
    async with firmware_process(FirmwareRequest(kind, location)) as fw:  # type: ignore[arg-type]
        assert fw.ports is not None
        sitl = subprocess.Popen(
            [sys.executable, "-m", "sitl", "--follow", f"listen:{fw.ports.second_port}",
             "--autopilot", kind, "--camera-port", "0", "--control-port", "0",
             "--truth", str(out / "truth.jsonl")],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
        )
        assert sitl.stdout is not None
        info = json.loads(sitl.stdout.readline())
        cfg = out / "svc.yaml"
        cfg.write_text(
            f'link: {{address: "{fw.mavlink_url}", health_timeout_s: 90}}\n'
            f'camera: {{kind: mjpeg, url: "{info["camera_url"]}", width_px: 256, '
            "height_px: 144}\n"
            f'recorder: {{directory: "{out}/logs"}}\n'
            f'control_socket: {{path: "{sock}"}}\n'
        )
        with (out / "svc.log").open("w") as log:
            svc = subprocess.Popen(["companion", "run", "--config", str(cfg)],
                                   stdout=subprocess.DEVNULL, stderr=log)
            ok = 0
            try:
                while not sock.exists():
                    time.sleep(0.2)
                time.sleep(3.0)
                for i in range(rounds):
                    r = _sh(f"companion arm -c {cfg} && companion takeoff -c {cfg}")
                    text = (r.stdout + r.stderr).strip().replace("\n", " | ")
                    print(i, "exit", r.returncode, text[:200], flush=True)
                    ok += r.returncode == 0
                    _sh(f"companion land -c {cfg}")
                    for _ in range(600):
                        if _armed(cfg) is False:
                            break
                        time.sleep(0.5)
            finally:
                svc.terminate()
                svc.wait(20)
                sitl.terminate()
                sitl.wait(20)
        print(json.dumps({"autopilot": kind, "arm_and_takeoff_ok": ok, "of": rounds}))


if __name__ == "__main__":
    asyncio.run(main(sys.argv[1], int(sys.argv[2])))
