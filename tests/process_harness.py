"""A real Ctrl-C for a mrcosim command run as its own process group (the tests of the interrupt paths)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable


def interrupt_when(args: list[str], ready: Callable[[list], bool], settle: float = 0.0,
                   timeout: float = 120.0) -> tuple[subprocess.Popen, list, str]:
    """Start ``mrcosim ARGS`` with SIGINT at its default, wait until ``ready(children)`` holds (children: the
    psutil processes below it, the workers) or the command ends, wait ``settle`` s more, send SIGINT and
    collect. Returns (the finished process, the children seen, its stderr); a process that will not end
    is killed with its whole group."""
    import psutil
    proc = subprocess.Popen([str(Path(sys.executable).parent / "mrcosim"), *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + timeout
        children = []
        while time.monotonic() < deadline and proc.poll() is None:
            children = psutil.Process(proc.pid).children(recursive=True)
            if ready(children):
                break
            time.sleep(0.1)
        time.sleep(settle)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    return proc, children, err


def no_process_left(children: list) -> bool:
    """Every one of ``children`` (psutil processes) has ended (or is a zombie of its ended parent)."""
    import psutil
    psutil.wait_procs(children, timeout=30)
    return not [c for c in children if c.is_running() and c.status() != psutil.STATUS_ZOMBIE]
