"""Where the shipped scenarios and models are, found through the package (``importlib.resources``), so
a normal install finds them as a checkout does: ``rlnav/_shipped/`` holds links to the checkout's
top-level ``scenarios/`` and ``models/``, which a built wheel carries as files."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

# resolved: a checkout names them by their own paths (scenarios/scn1b.yaml), as before the links
_SHIPPED = Path(str(files("rlnav") / "_shipped"))    # a wheel installs as files: a real folder
SCENARIO_DIR = (_SHIPPED / "scenarios").resolve()
MODELS_DIR = (_SHIPPED / "models").resolve()
