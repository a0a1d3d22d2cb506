"""Which calibrated profile scores which vehicle: a directory of profile JSON files.

``DIR/<sysid>.json`` for one vehicle, else ``DIR/default.json``, else, when the
directory holds exactly one profile, that one for every vehicle.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import SkydriftError
from ..profile import VehicleProfile


class ProfileSet:
    """The profiles of a directory, loaded once each (see the module docstring)."""

    def __init__(self, directory: Path) -> None:
        directory = Path(directory)
        if not directory.is_dir():
            raise SkydriftError(f"--profiles {directory} is not a directory")
        self.directory = directory
        self.files = sorted(p for p in directory.glob("*.json") if p.is_file())
        if not self.files:
            raise SkydriftError(f"--profiles {directory} holds no profile (*.json from `skydrift calibrate`)")
        self._loaded: dict[Path, VehicleProfile] = {}
        for p in self.files:  # load all now: a broken file is unusable input at start, not a crash later
            try:
                self._loaded[p] = VehicleProfile.load(p)
            except (SkydriftError, ValueError, OSError, KeyError, TypeError) as exc:
                raise SkydriftError(f"cannot use profile {p}: {exc}") from exc
        self.default = directory / "default.json" if (directory / "default.json").is_file() else (
            self.files[0] if len(self.files) == 1 else None)

    def path_for(self, sysid: int) -> Path | None:
        """The profile file of a vehicle (None when the directory has none for it)."""
        own = self.directory / f"{int(sysid)}.json"
        return own if own in self._loaded else self.default

    def load(self, path: Path) -> VehicleProfile:
        return self._loaded[path]
