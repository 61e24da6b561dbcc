"""Evidence stages: frames in, per-pixel target-evidence maps (H x W float32 >= 0) out.

Built-ins: ``hsv`` (colour mask) and ``flow`` (optical-flow residual). Others come through the
entry-point group ``companion.evidence`` (see :mod:`companion.evidence.registry`)::

    stage = create_stage({"kind": "hsv", "hue_ranges_deg": [[90, 150]]})
    evidence = stage.process(frame)
"""

from __future__ import annotations

from companion.evidence.base import EvidenceStage, EvidenceStageConfig, check_frame
from companion.evidence.config import FlowConfig, HsvConfig
from companion.evidence.registry import (
    ENTRY_POINT_GROUP,
    EvidenceConfig,
    StagePlugin,
    available_stages,
    create_stage,
    parse_evidence_config,
)

__all__ = [
    "ENTRY_POINT_GROUP",
    "EvidenceConfig",
    "EvidenceStage",
    "EvidenceStageConfig",
    "FlowConfig",
    "HsvConfig",
    "StagePlugin",
    "available_stages",
    "check_frame",
    "create_stage",
    "parse_evidence_config",
]
