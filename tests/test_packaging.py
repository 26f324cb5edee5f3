"""Packaging: the wheel holds every package under tamarl_jax/ and, as the package
``tamarl_jax.configs``, every YAML config of the top-level configs/ folder; a plain install of it
(the wheel unpacked on its own on the import path) finds and loads the shipped configs by name."""

import glob
import importlib.metadata
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

# what setuptools reads to build the wheel (pyproject.toml names README.md as the long description)
SOURCES = ("pyproject.toml", "README.md", "tamarl_jax", "configs")


def _version(dist: str) -> tuple[int, ...]:
    try:
        v = importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return ()
    return tuple(int(part) for part in v.split(".")[:2] if part.isdigit())


def _can_build_here() -> bool:
    """Whether this interpreter meets pyproject.toml's build-system requirement (setuptools >= 68,
    and a bdist_wheel command: setuptools >= 70.1 has its own, older ones need the wheel
    package), so that the wheel builds without an isolated build environment."""
    setuptools = _version("setuptools")
    return setuptools >= (68,) and (setuptools >= (70, 1) or _version("wheel") != ())


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> str:
    """A wheel built from a copy of the sources (so that no earlier build/ folder of the checkout can
    add stale files to it): without build isolation where this interpreter can build it, else in
    pip's isolated build environment, whose setuptools and wheel come from the configured package
    index."""
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        path = os.path.join(ROOT, name)
        if os.path.isdir(path):
            shutil.copytree(path, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy(path, src / name)
    out = tmp_path_factory.mktemp("wheel")
    isolation = ["--no-build-isolation"] if _can_build_here() else []
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", *isolation, "-q", "-w", str(out), str(src)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"{' '.join(cmd)} failed:\n{r.stdout}\n{r.stderr}"
    (path,) = glob.glob(os.path.join(out, "*.whl"))
    return path


def test_wheel_holds_every_package_and_every_config(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    yamls = sorted(f for f in os.listdir(os.path.join(ROOT, "configs")) if f.endswith(".yaml"))
    assert yamls, "no YAML config in configs/"
    missing = [f for f in yamls if f"tamarl_jax/configs/{f}" not in names]
    assert not missing, f"configs missing from the wheel: {missing}"
    assert "tamarl_jax/configs/__init__.py" in names
    # pyproject.toml lists the packages by name: a new subpackage must be added there
    packages = sorted(os.path.relpath(d, ROOT) for d, _, files in os.walk(os.path.join(ROOT, "tamarl_jax"))
                      if "__init__.py" in files)
    missing = [d for d in packages if f"{d}/__init__.py" not in names]
    assert not missing, f"packages missing from the wheel (add them to pyproject.toml's packages): {missing}"


def test_installed_wheel_loads_shipped_configs_by_name(wheel, tmp_path):
    site = tmp_path / "site"
    zipfile.ZipFile(wheel).extractall(site)
    script = textwrap.dedent("""
        import os, sys
        import tamarl_jax
        from tamarl_jax.envs.config import CONFIG_DIR, load
        from tamarl_jax.train.config import config_names, resolve_config

        site = sys.argv[1]
        assert tamarl_jax.__file__.startswith(site), tamarl_jax.__file__
        assert CONFIG_DIR == os.path.join(site, "tamarl_jax", "configs"), CONFIG_DIR
        assert load("simple").n_arms > 0
        assert resolve_config("tiny") == os.path.join(CONFIG_DIR, "train_tiny.yaml")
        print(" ".join(config_names()))
    """)
    env = dict(os.environ, PYTHONPATH=str(site), JAX_PLATFORMS="cpu")
    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    r = subprocess.run([sys.executable, "-c", script, str(site)], cwd=run_dir, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    shipped = sorted(f[len("train_"):-len(".yaml")] for f in os.listdir(os.path.join(ROOT, "configs"))
                     if f.startswith("train_") and f.endswith(".yaml"))
    assert r.stdout.split() == shipped
