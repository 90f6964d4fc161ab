"""The learned front-ends (torch stays inside this package).

A process forked after torch has run an operator on its OpenMP thread pool inherits the
pool's state but not its threads: torch's next parallel operator in the child waits for
them forever (seen as a hung benchmark child running the SMPL fit). Every forked child
therefore runs torch on one thread (``os.register_at_fork``, registered when this package
is imported; torch itself is not imported here).
"""

from __future__ import annotations

import os
import sys


def _torch_one_thread_after_fork() -> None:
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_torch_one_thread_after_fork)
