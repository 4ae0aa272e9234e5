"""A wheelhouse made from the distributions installed in this interpreter's environment.

The packaging test installs the project's wheel into a fresh venv *with its declared
dependencies*, offline: pip resolves them with `--no-index --find-links` against wheels
repacked here from what `make setup` already installed (same files, same versions), so
no network and no pip cache are needed and a dependency missing from pyproject.toml is
missing in the fresh venv too.
"""
from __future__ import annotations

import zipfile
from importlib import metadata
from pathlib import Path

SKIP = {"platoon-sim", "pip", "setuptools"}  # the project itself comes from its own wheel
INSTALL_ONLY = {"INSTALLER", "REQUESTED", "direct_url.json"}  # written by the installer, not part of a wheel


def _tag(dist: metadata.Distribution) -> str:
    """The compressed tag set of a wheel name (`py2.py3-none-any`) from the dist's WHEEL file."""
    tags = [line.split(":", 1)[1].strip().split("-") for line in (dist.read_text("WHEEL") or "").splitlines()
            if line.startswith("Tag:")]
    if not tags:
        raise ValueError(f"{dist.metadata['Name']}: no WHEEL tags (not installed from a wheel)")
    return "-".join(".".join(dict.fromkeys(t[i] for t in tags)) for i in range(3))


def repack(dist: metadata.Distribution, out: Path) -> Path:
    """Zip an installed distribution's files (as listed in its RECORD) back into a wheel."""
    name = dist.metadata["Name"].replace("-", "_").replace(".", "_")
    path = out / f"{name}-{dist.version}-{_tag(dist)}.whl"
    base = Path(dist.locate_file(""))
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        for f in dist.files or []:
            rel = str(f)
            if rel.startswith("..") or "__pycache__" in rel:  # scripts are regenerated, bytecode recompiled
                continue
            if ".dist-info/" in rel and f.name in INSTALL_ONLY:
                continue
            if (base / f).is_file():
                z.write(base / f, rel)
    return path


def build(out: Path) -> Path:
    """Repack every installed distribution but the project itself into `out`."""
    out.mkdir(parents=True, exist_ok=True)
    seen = set()
    for dist in metadata.distributions():
        name = dist.metadata["Name"].lower()
        if name in SKIP or name in seen:
            continue
        seen.add(name)
        repack(dist, out)
    return out
