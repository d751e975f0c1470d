"""The package as a user gets it: the wheel built by the PyPA's builder, installed into a
fresh venv, run from another folder (issue 14, Must show 3)."""

import base64
import hashlib
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import venv
import zipfile
from importlib.metadata import version
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # end to end (scripts/test -m 'not slow': the quick loop)

REPO = Path(__file__).resolve().parents[1]
SKIP = shutil.ignore_patterns(".venv", ".git", "__pycache__", "build", "dist", "*.egg-info",
                              "runs", ".pytest_cache", ".ruff_cache")


def test_every_package_is_in_pyproject():
    """pyproject.toml lists the packages by name, each room under the one name lowg (the
    top-level folders mapped by package-dir, data/ as lowg.pipeline.data; the folders of
    data files, data/day and tune/firmware/c, are packages too): a new one must be added
    there, or a wheel would ship without it."""
    listed = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = [p.parent.relative_to(REPO).parts for p in REPO.glob("*/**/__init__.py")
               if ".venv" not in p.parts]
    found = {".".join(parts if parts[0] == "lowg" else ("lowg", *parts)) for parts in folders
             if parts[0] not in ("data", "tests", "bench")}
    assert set(listed["packages"]) == found | {"lowg.pipeline.data", "lowg.pipeline.data.day",
                                                "lowg.tune.firmware.c"}
    rooms = ("pipeline", "rig", "identify", "tune", "reports")
    assert listed["package-dir"] == {"lowg": "lowg", "lowg.pipeline.data": "data",
                                     **{f"lowg.{r}": r for r in rooms}}
    assert all(p.split(".")[0] == "lowg" for p in listed["packages"])


def _build(src: Path, out: Path) -> Path:
    """The wheel of the project in ``src``, built by the PyPA's builder into ``out`` with
    the backend installed here (the test extra's setuptools; no isolated environment, which
    would download one: the test runs without a package index)."""
    built = subprocess.run([sys.executable, "-m", "build", "--wheel", "--no-isolation",
                            "--outdir", str(out), str(src)], capture_output=True, text=True,
                           check=False)
    assert built.returncode == 0, built.stdout[-2000:] + built.stderr[-2000:]
    (wheel,) = out.glob("*.whl")
    return wheel


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """lowg's wheel, built in a copy of the tree (the build leaves nothing in the clone)."""
    src = tmp_path_factory.mktemp("src") / "lowg"
    shutil.copytree(REPO, src, ignore=SKIP)
    return _build(src, tmp_path_factory.mktemp("dist"))


def _fresh_venv(path: Path, *wheels: Path) -> Path:
    """A new venv at ``path`` with ``wheels`` installed (no dependencies, no index); its
    python."""
    venv.create(path, with_pip=True)
    py = path / "bin" / "python"
    for w in wheels:
        installed = subprocess.run([py, "-m", "pip", "install", "--quiet", "--no-deps",
                                    "--no-index", str(w)], capture_output=True, text=True,
                                   check=False)
        assert installed.returncode == 0, installed.stderr
    return py


def test_wheel_installs_and_runs_from_another_folder(wheel, tmp_path):
    """Installed without its dependencies into a fresh venv that borrows this venv's
    installed ones through PYTHONPATH (no .pth of this venv runs: the editable lowg is not
    seen), run elsewhere."""
    fresh = tmp_path / "fresh"
    py = _fresh_venv(fresh, wheel)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {**os.environ, "PYTHONPATH": sysconfig.get_paths()["purelib"]}
    env.pop("LOWG_CONFIG", None)

    def run(*args):
        return subprocess.run(args, cwd=elsewhere, env=env, capture_output=True, text=True,
                              check=False)

    version = run(fresh / "bin" / "lowg", "--version")
    assert version.returncode == 0, version.stderr
    assert version.stdout.strip() == "lowg " + tomllib.loads(
        (REPO / "pyproject.toml").read_text())["project"]["version"]
    model = run(fresh / "bin" / "lowg", "model", "--mass", "30", "--json")
    assert model.returncode == 0, model.stderr
    doc = json.loads(model.stdout)
    assert doc["mass_kg"] == 30.0
    assert doc["weight_n"] == pytest.approx(294.0, rel=1e-12)  # 30 kg at 9.8 m/s^2
    where = run(py, "-c", "from lowg.pipeline.config import DEFAULT_RIG_CONFIG as c, DEMO_DAY "
                "as d; import lowg.pipeline; print(lowg.pipeline.__file__); print(c); "
                "print(len(list(d.glob('*.mcap'))))")
    module, config, day = where.stdout.split()
    site = fresh / "lib"
    assert Path(module).is_relative_to(site)  # the wheel's copy, not the clone's
    assert Path(config).is_relative_to(site)
    assert Path(config).read_bytes() == (REPO / "data" / "rig.toml").read_bytes()
    assert int(day) == len(list((REPO / "data" / "day").glob("*.mcap"))) == 4
    assert run(py, "-m", "lowg", "--version").stdout == version.stdout


def _their_identify(tmp: Path) -> Path:
    """A wheel of another project that installs the top-level package ``identify``: the
    three files of the wheel format (PEP 427), so that no build backend is needed."""
    path = tmp / "identify-2.6.0-py3-none-any.whl"
    files = {"identify/__init__.py": 'OWNER = "another project"\n',
             "identify-2.6.0.dist-info/METADATA": "Metadata-Version: 2.1\nName: identify\n"
                                                 "Version: 2.6.0\n",
             "identify-2.6.0.dist-info/WHEEL": "Wheel-Version: 1.0\nGenerator: lowg-tests\n"
                                              "Root-Is-Purelib: true\nTag: py3-none-any\n"}
    record = [f"{n},sha256={_urlsafe_sha256(t.encode())},{len(t.encode())}"
              for n, t in files.items()]
    files["identify-2.6.0.dist-info/RECORD"] = "\n".join(
        [*record, "identify-2.6.0.dist-info/RECORD,,"]) + "\n"
    with zipfile.ZipFile(path, "w") as z:
        for name, text in files.items():
            z.writestr(name, text)
    return path


def _urlsafe_sha256(data: bytes) -> str:
    return base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()


def test_lowg_owns_one_name_beside_another_projects_identify(wheel, tmp_path):
    """Issue 24: another project's top-level ``identify`` (pre-commit's has that name;
    here a stand-in, offline) installed first, then lowg: ``import identify`` is
    theirs, lowg runs, and uninstalling lowg leaves theirs whole."""
    py = _fresh_venv(tmp_path / "fresh", _their_identify(tmp_path), wheel)
    env = {**os.environ, "PYTHONPATH": sysconfig.get_paths()["purelib"]}

    def run(*args):
        return subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True,
                              check=False)

    check = "import identify; print(identify.OWNER, identify.__file__)"
    site = tmp_path / "fresh" / "lib"
    owner, where = run(py, "-c", check).stdout.rsplit(" ", 1)
    assert owner == "another project"
    assert Path(where.strip()).is_relative_to(site)
    assert run(tmp_path / "fresh" / "bin" / "lowg", "--version").returncode == 0

    def pip(*args):  # without the borrowed PYTHONPATH: there pip would find this venv's lowg
        return subprocess.run([py, "-m", "pip", *args], capture_output=True, text=True,
                              check=False)

    shown = pip("show", "-f", "lowg").stdout
    installed = [f.strip() for f in shown.split("Files:")[1].splitlines() if f.strip()]
    assert installed
    tops = {f.split("/")[0] for f in installed}  # ".." the script in bin/
    assert tops - {"..", "lowg"} == {f"lowg-{version('lowg')}.dist-info"}
    removed = pip("uninstall", "-y", "lowg")
    assert removed.returncode == 0, removed.stderr
    assert "Successfully uninstalled lowg" in removed.stdout
    assert run(py, "-c", check).stdout.split(" ", 2)[:2] == ["another", "project"]
    assert run(py, "-c", "import lowg").returncode == 1
