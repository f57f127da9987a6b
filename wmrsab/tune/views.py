"""Optuna's own views of a tune's feasible trials (its matplotlib visualisations): which searched
field matters (PED-ANOVA importance), each field against the objective (slices), and all fields at once
(parallel coordinates). Drawn from trials.parquet's rows, the objective itself as the value (not the
penalised value CMA-ES is told, nor the 1e9 of a diverged candidate)."""

from __future__ import annotations

import warnings
from pathlib import Path

from wmrsab.tune.judge import objective_names, objective_words
from wmrsab.tune.study import distributions

VIEWS = {
    "importance.png": "plot_param_importances",
    "slice.png": "plot_slice",
    "parallel.png": "plot_parallel_coordinate",
}


def _feasible_study(spec, frame):
    """An in-memory study of the tuner's feasible trials, valued by the first objective."""
    import optuna

    name = objective_names(spec)[0]
    study = optuna.create_study(direction="minimize")
    dists = distributions(spec)
    integer = {s.name: s.integer for s in spec.search}
    rows = frame[(frame["study"] == "tuner") & (frame["status"] == "ok")]
    for _, row in rows.iterrows():
        params = {k: (int(row[k]) if integer[k] else float(row[k])) for k in dists}
        study.add_trial(optuna.trial.create_trial(params=params, distributions=dists, value=float(row[name])))
    return study, name


def draw(spec, frame, out: Path) -> tuple[list[Path], str]:
    """The views as PNG files in out, and a sentence for tune.md (what they show, or why not drawn)."""
    import matplotlib.pyplot as plt
    import optuna
    from matplotlib.ticker import NullFormatter
    from optuna.visualization import matplotlib as views

    study, name = _feasible_study(spec, frame)
    if len(study.trials) < 2:
        return (
            [],
            f"Optuna's views (importance, slices, parallel coordinates) not drawn: {len(study.trials)} feasible trial(s).\n",
        )
    files = []
    words = objective_words(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        for filename, view in VIEWS.items():
            if view == "plot_param_importances" and len(spec.search) < 2:
                continue  # one field: nothing to rank
            axes = getattr(views, view)(study, target_name=words)
            flat = list(axes.flat) if hasattr(axes, "flat") else [axes]
            for ax in flat:  # Optuna labels every minor tick of a log axis: they overlap
                ax.xaxis.set_minor_formatter(NullFormatter())
            fig = flat[0].figure
            fig.set_size_inches(max(6.0, fig.get_size_inches()[0]), max(4.0, fig.get_size_inches()[1]))
            fig.savefig(out / filename, dpi=110, bbox_inches="tight")  # its colour bar: no tight_layout
            plt.close(fig)
            files.append(out / filename)
    shown = ", ".join(f"`{f.name}`" for f in files)
    return files, (
        f"Optuna's views of the {len(study.trials)} feasible trials, valued by their {words}: {shown} "
        "(importance: Optuna's PED-ANOVA, how far each field's values among the best 10 % of trials "
        "stand from all of them; deterministic, no model fitted).\n"
    )
