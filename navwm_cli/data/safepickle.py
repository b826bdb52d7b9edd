"""A restricted unpickler for ``traj_data.pkl`` files from strangers.

``pickle.load`` runs arbitrary code. This unpickler resolves only the few
globals that numpy needs to rebuild arrays and scalars; any other global (a
function, a class, ``os.system``...) is refused before anything is called.
Lists, dicts, tuples, strings and numbers need no globals and load as usual.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

from navwm_cli.errors import DataError, UnsafePickleError

_ALLOWED: set[tuple[str, str]] = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"),
    ("numpy._core.numeric", "_frombuffer"),
    ("_codecs", "encode"),  # Python 2-era pickles store array bytes as latin-1 text
    ("builtins", "bytearray"),
    ("collections", "OrderedDict"),
}


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that admits numpy arrays, lists, dicts and numbers only."""

    def __init__(self, file: io.BufferedIOBase, source: str) -> None:
        super().__init__(file, encoding="latin1")
        self.source = source

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise UnsafePickleError(
            f"{self.source}: refused to unpickle global {module}.{name}; "
            "traj_data.pkl may hold only numpy arrays, lists, dicts and numbers"
        )

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"{self.source}: refused a persistent id in the pickle")


def safe_load(path: str | Path) -> Any:
    """Load a pickle file with :class:`RestrictedUnpickler`."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror})") from None
    return safe_loads(data, str(path))


def safe_loads(data: bytes, source: str = "<bytes>") -> Any:
    """Load pickled ``data`` with :class:`RestrictedUnpickler`."""
    try:
        return RestrictedUnpickler(io.BytesIO(data), source).load()
    except UnsafePickleError:
        raise
    except Exception as exc:  # truncated or corrupt pickles raise many types
        raise DataError(f"{source}: not a readable pickle ({exc.__class__.__name__}: {exc})") from None
