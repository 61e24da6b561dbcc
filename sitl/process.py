"""What the SITL process itself needs to live as someone's child.

Tools start it as ``python -m sitl --die-with-parent ...`` (the one launcher is
:mod:`companion.missions.sitl_process`; ``sitl`` never imports ``companion``). With that flag the
SITL asks the kernel to SIGTERM it when its parent dies (Linux ``PR_SET_PDEATHSIG``), so a
launcher killed by SIGKILL leaves no vehicle behind. Elsewhere the flag does nothing.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> bool:
    """Ask the kernel to send us SIGTERM when our parent exits; True when it was arranged.

    If the parent died while the request was being made (we were re-parented), SIGTERM
    ourselves at once, as the kernel would have.
    """
    if not sys.platform.startswith("linux"):
        return False
    parent = os.getppid()
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        return False
    if os.getppid() != parent:
        os.kill(os.getpid(), signal.SIGTERM)
    return True
