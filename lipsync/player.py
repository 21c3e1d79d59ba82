"""The report's 3D player: its script beside the report, and the script twin of each ``.glb``.

The player (``player/player.js`` in the repository, bundled with three.js from npm into one
classic script by ``npm run build``, see the Makefile's ``env``) is copied beside the report as
:data:`PLAYER_SCRIPT` by :func:`install_player`, and loaded by the page on the first click.

A page opened from disk (``file:``) may load classic scripts from files beside it, but the
browser refuses it the bytes of a ``.glb`` (``fetch`` and XHR of ``file:`` URLs, and ES
modules, are blocked). So every ``.glb`` the report plays has a twin ``<name>.glb.js``
(:func:`twin_path`, written by :func:`write_glb_script`) of one line::

    window.lipsyncGlbLoaded(document.currentScript, "<the .glb, base64>");

From a web server the player fetches the ``.glb`` itself.
"""

import base64
import shutil
from pathlib import Path

from lipsync.atomic import atomic_path, write_text
from lipsync.errors import InputError

#: Where the player's script goes, relative to the report's folder.
PLAYER_SCRIPT = "report_files/player.js"
#: The bundle ``npm run build`` writes, relative to the repository.
BUNDLE = Path("player") / "dist" / "player.js"


def twin_path(glb):
    """The script twin of a ``.glb``: ``<name>.glb.js`` beside it."""
    glb = Path(glb)
    return glb.with_name(glb.name + ".js")


def write_glb_script(glb):
    """Write the script twin of ``glb`` (module docstring), atomically; returns its path.

    Raises
    ------
    InputError
        ``glb`` is missing or not a binary glTF.
    """
    glb = Path(glb)
    try:
        data = glb.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read the glTF file: {exc.strerror}", glb) from None
    if data[:4] != b"glTF":
        raise InputError("not a binary glTF (.glb) file", glb)
    twin = twin_path(glb)
    write_text(twin, 'window.lipsyncGlbLoaded(document.currentScript, "'
               + base64.b64encode(data).decode("ascii") + '");\n')
    return twin


def install_player(bundle, report_dir):
    """Copy the player's bundle to ``<report_dir>/PLAYER_SCRIPT``, atomically; returns the copy.

    Raises
    ------
    InputError
        The bundle is missing (the npm set-up has not run).
    """
    bundle = Path(bundle)
    if not bundle.is_file():
        raise InputError("the report's 3D player is not built: run `make env` (npm ci, npm run build)", bundle)
    dest = Path(report_dir) / PLAYER_SCRIPT
    with atomic_path(dest) as tmp:
        shutil.copyfile(bundle, tmp)
    return dest
