"""Locate generated/, read its layout, and refuse stale or edited generated code."""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

from wmrsab.errors import StaleGeneratedCode, WmrsabError

_PKG = Path(__file__).resolve().parent.parent  # the wmrsab package
_SOURCE_ROOT = _PKG.parent


def generated_dir() -> Path:
    """generated/ of a source checkout (editable install), else the copy inside the wheel."""
    for cand in (_SOURCE_ROOT / "generated", _PKG / "_generated"):
        if (cand / "manifest.json").exists():
            return cand
    raise StaleGeneratedCode("generated code not found: run `nox -s derive` in a source checkout")


@cache
def model_json() -> dict:
    """generated/model.json as a dict (its layout and the parameter table), without the hash checks
    of load_model(): the scenario schema is read from it at import."""
    path = generated_dir() / "model.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise StaleGeneratedCode(f"{path}: unreadable ({exc}): run `nox -s derive`") from None


def manifest_digest(root: Path) -> str:
    """A short hash identifying one generated/ (its manifest)."""
    return hashlib.sha256((root / "manifest.json").read_bytes()).hexdigest()[:12]


def _checkout_of(start: Path) -> Path | None:
    """The wmrsab source checkout containing start (a folder with derive/, generated/ and a
    pyproject.toml naming wmrsab), if any."""
    for folder in (start, *start.parents):
        pyproject = folder / "pyproject.toml"
        if (folder / "derive").is_dir() and (folder / "generated" / "manifest.json").is_file() and pyproject.is_file():
            try:
                if 'name = "wmrsab"' in pyproject.read_text():
                    return folder
            except OSError:
                return None
    return None


def refuse_other_checkout(cwd: Path | None = None) -> None:
    """Run inside a checkout whose generated/ differs from the one in use: refuse (exit 3).

    The usual cause: a non-editable install (its own copy of generated/) after `python -m derive`
    rewrote the checkout's. WMRSAB_ANY_CHECKOUT=1 skips the check."""
    if os.environ.get("WMRSAB_ANY_CHECKOUT") == "1":
        return
    checkout = _checkout_of((cwd or Path.cwd()).resolve())
    if checkout is None:
        return
    theirs, ours = checkout / "generated", generated_dir()
    if theirs.resolve() == ours.resolve():
        return
    a, b = manifest_digest(theirs), manifest_digest(ours)
    if a != b:
        raise StaleGeneratedCode(
            f"this checkout's generated/ ({theirs}, manifest {a}) differs from the generated code this wmrsab "
            f"runs ({ours}, manifest {b}): for model work install the checkout with `pip install -e .`, "
            "or reinstall it with `pip install .`"
        )


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass(frozen=True)
class Model:
    """The layout of the emitted functions (state, parameter and output names)."""

    root: Path
    state: tuple[str, ...]
    params: tuple[str, ...]
    outputs: tuple[str, ...]
    variants: tuple[str, ...]
    max_orders: tuple[int, int, int]
    default_orders: tuple[int, int, int]
    output_hashes: dict[str, str]
    comparison_loops: dict[str, dict[str, tuple[str, ...]]]  # name -> state, params, outputs
    plant_params: tuple[str, ...] = ()
    plant_state: tuple[str, ...] = ()
    currents: tuple[str, ...] = ()  # the armature currents (simulation.current_tol)
    reference_data: tuple[str, ...] = ()  # the data input d of every loop (a path's derivatives)
    monitors: dict[str, tuple[str, ...]] = field(default_factory=dict)  # loop -> what its runs watch per step

    @property
    def loops(self) -> tuple[str, ...]:
        """Every closed loop the compiled library can run: the SAB variants and the comparisons."""
        return self.variants + tuple(self.comparison_loops)

    def layout(self, loop: str) -> dict[str, tuple[str, ...]]:
        """The state, params and outputs names of one closed loop: an SAB variant or a comparison."""
        if loop in self.variants:
            return {"state": self.state, "params": self.params, "outputs": self.outputs}
        if loop in self.comparison_loops:
            return self.comparison_loops[loop]
        raise WmrsabError(f"no closed loop {loop!r} in generated/model.json")

    def index(self, names: tuple[str, ...], name: str) -> int:
        return names.index(name)


@cache
def load_model() -> Model:
    root = generated_dir()
    manifest = json.loads((root / "manifest.json").read_text())
    for name, digest in manifest["outputs"].items():
        path = root / name
        if not path.exists() or _sha(path) != digest:
            raise StaleGeneratedCode(f"generated/{name} does not match generated/manifest.json: run `nox -s derive`")
    derive_dir = _SOURCE_ROOT / "derive"
    if derive_dir.is_dir() and root == _SOURCE_ROOT / "generated":
        for name, digest in manifest["inputs"].items():
            path = derive_dir / name
            if not path.exists() or _sha(path) != digest:
                raise StaleGeneratedCode(f"derive/{name} changed after generated/ was written: run `nox -s derive`")
    failures = manifest.get("gate_failures", [])
    if failures:
        raise StaleGeneratedCode(
            f"{root} was written with {len(failures)} check(s) differing from derive/expected.py "
            f"(first: {failures[0]}): fix derive/ and rerun `python -m derive`"
        )
    m = json.loads((root / "model.json").read_text())
    return Model(
        root=root,
        state=tuple(m["state"]),
        params=tuple(m["params"]),
        outputs=tuple(m["outputs"]),
        variants=tuple(m["variants"]),
        max_orders=tuple(m["max_taylor_orders"]),
        default_orders=tuple(m["default_taylor_orders"]),
        output_hashes=manifest["outputs"],
        comparison_loops={
            k: {f: tuple(v[f]) for f in ("state", "params", "outputs", "not_modelled")}
            for k, v in m["comparison_loops"].items()
        },
        plant_params=tuple(m["plant_params"]),
        plant_state=tuple(m["plant_state"]),
        currents=tuple(m["armature_currents"]),
        reference_data=tuple(m["reference_data"]),
        monitors={k: tuple(v) for k, v in m["monitors"].items()},
    )
