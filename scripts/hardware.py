"""Run the controller on the real rig (or its emulator) over RS-232:
``python scripts/hardware.py --port /dev/ttyUSB0``. The body, with its examples (--help),
is scripts/rig_main.py."""

import sys
from pathlib import Path

if __name__ == "hardware":
    # This file has the name of the package it uses, and a script's own folder (scripts/)
    # leads sys.path, so `import hardware` in any script here finds this file first. Imported
    # so, it hands the importer the package instead: an import returns what sys.modules holds
    # under the name once the module has run. This is the one place that deals with the name.
    _here = Path(__file__).resolve().parent
    _path = list(sys.path)
    sys.path[:] = [p for p in _path if Path(p or ".").resolve() != _here]
    del sys.modules["hardware"]
    try:
        import hardware as _package
    finally:
        sys.path[:] = _path
    sys.modules["hardware"] = _package
elif __name__ == "__main__":
    import one_blas_thread  # noqa: F401  (before numpy: see its docstring)
    from rig_main import main

    raise SystemExit(main())
