"""The layers of docs/architecture.md: flight, comms and trust import no torch, PettingZoo,
gymnasium or rerun; skyfleet never imports sitl. Checked on the source (every import statement)
and at run time."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = {"torch", "pettingzoo", "gymnasium", "rerun"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("layer", ["flight", "comms", "trust"])
def test_core_layers_import_no_heavy_frameworks(layer):
    files = sorted((ROOT / "skyfleet" / layer).rglob("*.py"))
    assert files, layer
    for f in files:
        bad = _imports(f) & HEAVY
        assert not bad, f"{f.relative_to(ROOT)} imports {bad}"


def test_skyfleet_never_imports_sitl():
    for f in sorted((ROOT / "skyfleet").rglob("*.py")):
        assert "sitl" not in _imports(f), f"{f.relative_to(ROOT)} imports sitl"


def test_the_checker_sees_a_violation(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from torch import nn\n    import rerun as rr\n")
    assert _imports(bad) & HEAVY == {"torch", "rerun"}


def test_importing_core_layers_loads_no_heavy_framework():
    code = (
        "import sys, skyfleet.flight.kinematics, skyfleet.comms.channel, "
        "skyfleet.trust.reputation, skyfleet.trust.chain, skyfleet.config, "
        "skyfleet.lacnet.layout\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
        f"{sorted(HEAVY)!r})\nprint(','.join(bad))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


def _skyfleet_imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        out |= {n.split(".")[1] for n in names if n.startswith("skyfleet.") and "." in n}
    return out


@pytest.mark.parametrize(
    "layer,below",
    [
        ("comms", {"config", "jit", "comms"}),
        ("flight", {"config", "jit", "flight"}),
        ("trust", {"config", "jit", "comms", "trust"}),
    ],
)
def test_core_layers_import_only_what_lies_below(layer, below):
    for f in sorted((ROOT / "skyfleet" / layer).rglob("*.py")):
        bad = _skyfleet_imports(f) - below
        assert not bad, f"{f.relative_to(ROOT)} imports skyfleet.{bad}"


def test_the_swarm_loads_no_learner_and_fly_no_framework():
    code = (
        "import sys, skyfleet.swarm.driver, skyfleet.commands.swarm\n"
        "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] == 'torch')))\n"
        "import numpy as np, skyfleet.commands.fly, skyfleet.swarm.solo as so, skyfleet.config\n"
        "sc = skyfleet.config.load_scenario('baseline')\n"
        "so.OwnObservation(sc, 6).build(np.zeros(3), 30.0, np.zeros(3))\n"
        f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {sorted(HEAVY)!r})))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


DRAWN = {
    "commands": {"brain", "cli", "config", "errors", "experiments", "flight", "lacnet",
                 "record", "swarm", "trust"},
    "experiments": {"brain", "config", "errors", "lacnet"},
    "brain": {"config", "errors", "jit", "lacnet"},
    "swarm": {"brain", "comms", "config", "flight", "lacnet", "record", "trust"},
    "lacnet": {"comms", "config", "flight", "jit", "trust"},
    "trust": {"comms", "config"},
    "comms": {"config", "jit"},
    "flight": {"config", "jit"},
    "errors": {"config"},
    "cli": {"errors"},
    "record": set(),
    "config": set(),
    "jit": set(),
}  # fmt: skip
"""docs/architecture.md's layer diagram: the packages each package imports."""


def test_the_diagram_draws_the_imports_between_packages():
    got: dict[str, set[str]] = {}
    for f in sorted((ROOT / "skyfleet").rglob("*.py")):
        parts = f.relative_to(ROOT / "skyfleet").parts
        pkg = parts[0].removesuffix(".py")
        if pkg in ("__init__", "__main__"):
            continue
        got.setdefault(pkg, set()).update(_skyfleet_imports(f) - {pkg})
    assert got == DRAWN
    text = " ".join((ROOT / "docs" / "architecture.md").read_text(encoding="utf-8").split())
    for pkg, below in DRAWN.items():
        if below:
            assert f"{pkg} → {', '.join(sorted(below))}" in text, pkg
