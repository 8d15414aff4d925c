"""The emulator's start handshake: its first line on stdout says it is on the bus.

Whoever starts a rig emulator (`abs-hil run`, `rig-sim bench`, the tests) waits for that
line before the first command. A child that exits, or says anything else first, did not
start; what it said, and its exit code, tell why.
"""

from __future__ import annotations

import os
import subprocess
from typing import Any

READY = "ready"  # in rig-sim's first stdout line: "rig-sim ready: <bus>, clock ..., params ..."


class NotReady(RuntimeError):
    def __init__(self, output: str, returncode: int):
        super().__init__(output or f"exit code {returncode}")
        self.output = output
        self.returncode = returncode


def start_ready(cmd: list[str], stderr: Any = subprocess.PIPE, new_session: bool = False,
                cwd: str | None = None) -> subprocess.Popen[str]:
    """Start `cmd` and return it once it has said READY; else stop it and raise NotReady.

    new_session: setsid in the child (preexec_fn, not start_new_session, which may vfork:
    a Ctrl-C between the vfork and the child's setsid would kill the child).
    """
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=stderr, text=True, cwd=cwd,
                            preexec_fn=os.setsid if new_session else None)
    assert proc.stdout is not None  # stdout=PIPE
    line = proc.stdout.readline()
    if READY in line:
        return proc
    if proc.poll() is None:
        proc.kill()
    proc.wait()
    said = line + (proc.stderr.read() if proc.stderr else "")
    proc.stdout.close()
    raise NotReady(said.strip(), proc.returncode)
