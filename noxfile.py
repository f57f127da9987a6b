"""Sessions: tests, derive (and derive -- --check), lint, docs, bench, bench-integrators, bench-tune."""

import nox

nox.options.sessions = ["tests", "lint"]
nox.options.default_venv_backend = "venv"


@nox.session
def tests(session: nox.Session) -> None:
    session.install(".[test,derive]")
    session.run("pytest", *session.posargs)


@nox.session
def derive(session: nox.Session) -> None:
    """Regenerate generated/ from derive/; `nox -s derive -- --check` only checks."""
    session.install(".[derive]")
    session.run("python", "-m", "derive", *session.posargs, env={"PYTHONHASHSEED": "0"})


@nox.session
def lint(session: nox.Session) -> None:
    session.install("ruff==0.17.7", "mypy==2.4.1", ".")  # as .ci/run
    session.run("ruff", "check", "wmrsab", "derive", "tests", "noxfile.py", "benchmarks")
    session.run("ruff", "format", "--check", "wmrsab", "derive", "tests", "noxfile.py", "benchmarks")
    session.run("mypy", "wmrsab", "tests/typing")


@nox.session
def docs(session: nox.Session) -> None:
    """The docs site (docs/, the API from the docstrings), warnings as errors: `nox -s docs -- serve` to browse."""
    session.install(".[docs]")
    if session.posargs[:1] == ["serve"]:
        session.run("mkdocs", "serve", env={"NO_MKDOCS_2_WARNING": "1"})
    else:
        session.run("mkdocs", "build", "--strict", env={"NO_MKDOCS_2_WARNING": "1"})


@nox.session
def export(session: nox.Session) -> None:
    """`wmrsab export` of examples/sampled-1khz.toml into a temporary folder, replayed, sanitized and,
    when Debian's gcc-arm-none-eabi is installed, built for a Cortex-M4F (code size, stack use); then
    the exported step in both precisions held for 8 h of simulated time at 1 kHz
    (benchmarks/export_hours.py, about 4 min: `nox -s export -- --hours 1` for less)."""
    import shutil

    session.install(".[mujoco]")  # the single export measures itself in the MuJoCo loop
    tmp = session.create_tmp()
    out = tmp + "/controller"
    session.run("wmrsab", "export", "--scenario", "examples/sampled-1khz.toml", "--out", out)
    session.run("make", "-C", out, "check", "sanitize", external=True)
    if shutil.which("arm-none-eabi-gcc"):
        session.run("make", "-C", out, "m4", external=True)
    else:
        session.log("no arm-none-eabi-gcc: the Cortex-M4F build is skipped (apt-get install gcc-arm-none-eabi)")
    session.run("python", "benchmarks/export_hours.py", "--out", tmp + "/hours", *session.posargs)


@nox.session
def bench(session: nox.Session) -> None:
    session.install(".[test]")
    session.run("python", "benchmarks/bench.py", *session.posargs)


@nox.session(name="bench-integrators")
def bench_integrators(session: nox.Session) -> None:
    """Why the adaptive step stops at 25 ms: three ETD methods, three linear parts (about 4 min)."""
    session.install(".[test]")
    session.run("python", "benchmarks/bench_integrators.py", env={"OPENBLAS_NUM_THREADS": "1"})


@nox.session(name="bench-tune")
def bench_tune(session: nox.Session) -> None:
    """wmrsab tune: TPE against random search (three seeds), overhead against a sweep, the report's tune."""
    session.install(".[test]")
    session.run("python", "benchmarks/bench_tune.py", *session.posargs, env={"OPENBLAS_NUM_THREADS": "1"})
