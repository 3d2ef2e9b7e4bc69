"""The package as a user installs it: a wheel built from the repository carries and finds the shipped policies."""
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: What the policy controllers and deployment need at run time (checkpoints stay in the repository).
RUNTIME_FILES = ("policy.pt", "policy.json", "policy.onnx", "config.json")


def build_wheel(tmp_path: Path) -> Path:
    """``pip wheel --no-deps`` of a copy of the source tree (a copy: no build/ left in the checkout)."""
    src = tmp_path / "src"
    src.mkdir()
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / f, src / f)
    for d in ("smoothturn", "controllers", "planners", "eval", "assets"):
        shutil.copytree(ROOT / d, src / d, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "*.tmp"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(tmp_path / "dist"), str(src)], check=True, capture_output=True)
    (wheel,) = (tmp_path / "dist").glob("smoothturn-*.whl")
    return wheel


@pytest.mark.slow
def test_wheel_contains_and_finds_the_shipped_policies(tmp_path):
    wheel = build_wheel(tmp_path)
    names = set(zipfile.ZipFile(wheel).namelist())
    policies = ROOT / "assets" / "policies"
    shipped = sorted(p.parent.relative_to(policies).as_posix() for p in policies.rglob("policy.json"))
    assert {"smoothturn", "baseline"} <= set(shipped)
    for policy in shipped:  # a new policy folder needs its package-data entry in pyproject.toml
        for f in RUNTIME_FILES:
            assert f"smoothturn/assets/policies/{policy}/{f}" in names
    assert not [n for n in names if n.endswith("checkpoint.pt")]  # 4.5 MB each, training only
    assert {"smoothturn/controllers/policy.py", "smoothturn/eval/runner.py", "smoothturn/planners/__init__.py"} <= names

    # Installed as a plain (non-editable) package, run from outside the repository: both policies load
    # from the package's own files.
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    code = ("import smoothturn.controllers.policy as p; from smoothturn.controllers import make; "
            "from smoothturn.eval import default_controllers; "
            "print(p.ASSETS); print([make(n).path.name for n in ('smoothturn', 'baseline')]); "
            "print(default_controllers()[:2])")
    env = {**os.environ, "PYTHONPATH": str(site)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assets, loaded, defaults = out.stdout.strip().splitlines()
    assert Path(assets) == site / "smoothturn" / "assets" / "policies"
    assert loaded == "['smoothturn', 'baseline']" and defaults == "['smoothturn', 'baseline']"
