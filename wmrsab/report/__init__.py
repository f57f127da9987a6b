"""`wmrsab reproduce`: the report (build), the paper beside it (paper_check), other trajectories,
robustness sweeps, figures (plots) and run output (output)."""


def reproduce(*args, **kwargs):
    """Every scenario of Section 4 into one folder with report.md (see wmrsab.report.build)."""
    from wmrsab.report.build import reproduce as _reproduce

    return _reproduce(*args, **kwargs)


__all__ = ["reproduce"]
