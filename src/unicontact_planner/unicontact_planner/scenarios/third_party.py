"""Third-party assets for held-out benches and tests, fetched at run time, never vendored.

Meshes and robot descriptions that nobody here designed come from wheels on the same package
index the environment installs from (`pip download --no-deps`), unpacked once into a cache:

    robosuite==1.5.2   object meshes (bottle, bread, can, cereal, lemon, milk, ...) and
                       MJCF grippers / hands with meshes (models/assets/...)
    pybullet==3.2.7    pybullet_data: objects (duck, teddy, bunny, mug, toys, lego, jenga,
                       random_urdfs/000-999) and URDF grippers with meshes

Cache: $UNICONTACT_ASSET_CACHE, else ~/.cache/unicontact/assets. Only the members under the
asked-for prefixes are extracted (a wheel's code is never imported). Anything that cannot
be had (no network, no index) raises `AssetUnavailable` with the reason, so a test can
skip with it and a bench can say why.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path

from unicontact_perception.errors import UniContactError


class AssetUnavailable(UniContactError):
    """A third-party asset could not be fetched or unpacked (details: wheel, reason)."""

    status = "INVALID_INPUT"


@dataclass(frozen=True)
class WheelAsset:
    """One pinned wheel and the member prefixes of it that are worth unpacking."""

    name: str
    version: str
    prefixes: tuple[str, ...]

    @property
    def key(self) -> str:
        return f"{self.name}-{self.version}"


ROBOSUITE = WheelAsset("robosuite", "1.5.2", ("robosuite/models/assets/objects/",
                                              "robosuite/models/assets/grippers/"))
PYBULLET = WheelAsset("pybullet", "3.2.7", ("pybullet_data/",))

_LOCK = threading.Lock()


def cache_root() -> Path:
    """Where unpacked assets live [directory]."""
    env = os.environ.get("UNICONTACT_ASSET_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "unicontact" / "assets"


def _download(asset: WheelAsset, into: Path) -> Path:
    """The wheel file, downloaded with this interpreter's pip (same index, same options)."""
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--only-binary=:all:",
           "--disable-pip-version-check", "-q", "-d", str(into),
           f"{asset.name}=={asset.version}"]
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise AssetUnavailable(f"cannot download {asset.key}: {exc}", wheel=asset.key,
                               reason=str(exc)) from exc
    wheels = sorted(into.glob(f"{asset.name}-{asset.version}-*.whl"))
    if run.returncode != 0 or not wheels:
        tail = (run.stderr or run.stdout).strip().splitlines()[-3:]
        raise AssetUnavailable(f"cannot download {asset.key} from the package index: "
                               f"{' / '.join(tail) or 'no wheel'}", wheel=asset.key,
                               reason="\n".join(tail))
    return wheels[0]


def asset_dir(asset: WheelAsset) -> Path:
    """The unpacked members of `asset` (a directory laid out as inside the wheel), fetched
    and unpacked on first use. Raises AssetUnavailable."""
    target = cache_root() / asset.key
    done = target / ".complete"
    if done.is_file():
        return target
    with _LOCK:
        if done.is_file():
            return target
        cache_root().mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache_root(), prefix=".fetch-") as tmp:
            wheel = _download(asset, Path(tmp))
            staging = Path(tmp) / "unpacked"
            try:
                with zipfile.ZipFile(wheel) as archive:
                    members = [m for m in archive.namelist()
                               if m.startswith(asset.prefixes) and ".." not in m]
                    archive.extractall(staging, members)
            except (zipfile.BadZipFile, OSError) as exc:
                raise AssetUnavailable(f"cannot unpack {wheel.name}: {exc}",
                                       wheel=asset.key, reason=str(exc)) from exc
            (staging / ".complete").write_text(f"{len(members)} members\n")
            if target.exists():
                shutil.rmtree(target)
            staging.rename(target)
    return target


def robosuite_assets() -> Path:
    """robosuite's `models/assets` folder (objects/, grippers/)."""
    return asset_dir(ROBOSUITE) / "robosuite" / "models" / "assets"


def pybullet_data() -> Path:
    """The `pybullet_data` folder of the pybullet wheel."""
    return asset_dir(PYBULLET) / "pybullet_data"
