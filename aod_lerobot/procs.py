"""Child processes that die with the process that started them.

A render worker of `aod scenes make`, or a training the main job launches, must not outlive a killed
parent: on Linux the child asks the kernel to send it SIGKILL when its parent goes (`PR_SET_PDEATHSIG`);
elsewhere this is a no-op and the usual clean shutdown applies.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """In a child process: be killed when the parent exits (a subprocess `preexec_fn`, a pool `initializer`)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
    except OSError:
        return
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() == 1:  # the parent died before prctl took effect
        os._exit(1)
