"""Every camera example in docs/camera-and-evidence.md is a valid configuration."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

from companion.camera import parse_camera_config

DOC = Path(__file__).resolve().parents[2] / "docs" / "camera-and-evidence.md"
BLOCKS = [b for b in re.findall(r"```yaml\n(.*?)```", DOC.read_text(), re.S) if "camera:" in b]


def test_the_doc_has_camera_examples():
    assert len(BLOCKS) >= 9


@pytest.mark.parametrize("block", BLOCKS, ids=lambda b: b.split("kind:")[1].split()[0].strip(","))
def test_camera_example_parses(block: str):
    parse_camera_config(yaml.safe_load(block)["camera"])
