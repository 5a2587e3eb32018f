"""Locate robot descriptions shipped by the ``example-robot-data`` distribution.

``example-robot-data`` (PyPI, cmeel build) is data only: it installs no importable Python module, just a
folder ``<site-packages>/cmeel.prefix/share/example-robot-data/robots/<robot>_description/...``. URDFs
in it refer to meshes as ``package://example-robot-data/robots/...``, so the *share* folder
(``.../cmeel.prefix/share``) is what Pinocchio / MuJoCo loaders need as their package directory.

Nothing here is hard-coded to an absolute path: the folder is found at run time from the interpreter's
install scheme, the site-packages folders, and the distribution's own file list.
"""

from __future__ import annotations

import site
import sys
import sysconfig
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path

from p2popt.errors import HandError

__all__ = ["example_robot_data_share", "example_robot_urdf"]

_DIST = "example-robot-data"
_SUBDIR = Path("example-robot-data") / "robots"


def _candidate_shares() -> Iterator[Path]:
    """Yield folders that may contain ``example-robot-data/robots``, most likely first."""
    scheme = sysconfig.get_paths()
    site_dirs = [scheme.get("purelib"), scheme.get("platlib")]
    try:
        site_dirs += list(site.getsitepackages())
    except AttributeError:  # some virtualenv flavours lack it
        pass
    try:
        site_dirs.append(site.getusersitepackages())
    except AttributeError:
        pass
    for sdir in site_dirs:
        if sdir:
            yield Path(sdir) / "cmeel.prefix" / "share"
    # The distribution's own record of installed files (works for any install location).
    try:
        files = metadata.files(_DIST) or []
    except metadata.PackageNotFoundError:
        files = []
    for f in files:
        parts = Path(str(f)).parts
        if "example-robot-data" in parts and "share" in parts:
            k = parts.index("example-robot-data")
            if k > 0 and parts[k - 1] == "share":
                yield Path(f.locate()).parents[len(parts) - k - 1]
                break
    # Non-pip installs (conda, robotpkg, apt) put it under <prefix>/share.
    yield Path(sys.prefix) / "share"


def example_robot_data_share() -> Path:
    """Return the ``share`` folder holding ``example-robot-data/robots``.

    Pass the result as a package directory so ``package://example-robot-data/...`` URIs resolve.

    Returns:
        Absolute path of the folder ``<...>/share`` such that ``<share>/example-robot-data/robots``
        exists.

    Raises:
        HandError: ``example-robot-data`` is not installed (message gives the install command).
    """
    seen: list[Path] = []
    for share in _candidate_shares():
        if share in seen:
            continue
        seen.append(share)
        if (share / _SUBDIR).is_dir():
            return share.resolve()
    raise HandError(
        "the robot descriptions of 'example-robot-data' were not found (looked for "
        f"'{_SUBDIR}' under: {', '.join(str(s) for s in seen)}); "
        "install them with: pip install example-robot-data"
    )


def example_robot_urdf(relpath: str | Path) -> Path:
    """Return the path of a file inside ``example-robot-data/robots``.

    Args:
        relpath: Path relative to the ``robots`` folder, e.g.
            ``"allegro_hand_description/urdf/allegro_right_hand.urdf"``.

    Returns:
        Absolute path of the existing file.

    Raises:
        HandError: example-robot-data is missing, or it has no such file (the message lists the robot
            folders it does have).
    """
    robots = example_robot_data_share() / _SUBDIR
    path = robots / Path(relpath)
    if not path.is_file():
        available = sorted(p.name for p in robots.iterdir() if p.is_dir())
        raise HandError(
            f"'{relpath}' is not in example-robot-data ({robots}); robot folders there are: "
            f"{', '.join(available)}"
        )
    return path
