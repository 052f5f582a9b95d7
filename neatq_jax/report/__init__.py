"""``neatq report``: figures and tables of run directories.

:func:`build_report` draws everything a run directory holds (the thesis'
figures for its task, the per-generation curves, the network) into
``RUN_DIR/report/`` with a ``report.md`` and an ``index.html``; given several
runs of one task it writes their aggregate. :class:`ReportHook` does it at the
end of ``neatq train``. Needs matplotlib; without it, :func:`build_report`
raises a one-line ConfigError that says how to install it.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from neatq_jax import config as C
from neatq_jax.report.hook import ReportHook

INSTALL_HINT = ("neatq report needs matplotlib, which is not installed: "
                'pip install matplotlib (or pip install "neatq-jax[plot]")')


def build_report(run_dirs: Sequence[str | Path], out: str | Path | None = None
                 ) -> Path:
    """Write the report of ``run_dirs`` (one run, or several of one task) into
    ``out`` and return it. Default ``out``: ``RUN_DIR/report`` for one run,
    ``report/`` in the runs' common parent for several. Bad input raises a
    one-line :class:`~neatq_jax.config.ConfigError` and leaves no report behind.
    """
    try:  # matplotlib (and Pillow, which it needs) load here, not on import
        from neatq_jax.report import build
    except ImportError as err:
        if (err.name or "").split(".")[0] in ("matplotlib", "PIL"):
            raise C.ConfigError(INSTALL_HINT) from None
        raise
    return build.build_report(run_dirs, out)


__all__ = ["INSTALL_HINT", "ReportHook", "build_report"]
