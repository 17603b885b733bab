"""The command line of the training job: ``python -m dipole_trl.train [flags]``.

:func:`main` parses the flags (:func:`~dipole_trl.train.job.parse_config`; ``--help``
lists them) and runs :func:`~dipole_trl.train.loop.train`; a SIGTERM unwinds like Ctrl-C.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Sequence

from dipole_trl.configs.policy import ConfigError
from dipole_trl.train.job import parse_config
from dipole_trl.train.loop import train

__all__ = ["main"]


def _terminated(prog: str):
    def handler(signum: int, frame) -> None:
        print(
            f"{prog}: stopped by signal {signal.Signals(signum).name}; "
            "--resume continues from the last checkpoint",
            file=sys.stderr,
            flush=True,
        )
        sys.exit(128 + signum)

    return handler


def main(argv: Sequence[str] | None = None, prog: str = "dipole_trl.train") -> dict | None:
    """The command line: parses ``argv`` and runs :func:`~dipole_trl.train.loop.train`.

    SIGTERM (a scheduler's preemption) unwinds like Ctrl-C, so that collectors and worker
    processes shut down; the last periodic checkpoint is where ``--resume`` starts. It
    says so on stderr, naming ``prog``: a run ended this way is otherwise silent.
    """
    signal.signal(signal.SIGTERM, _terminated(prog))
    cfg = parse_config(argv)
    try:
        return train(cfg)
    except ConfigError as err:  # a reused --out, a resume with other flags: named, no traceback
        raise SystemExit(f"error: {err}") from None
