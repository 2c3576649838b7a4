"""Reading model and checkpoint files as data: tensors and plain containers only.

Every ``.pt`` file the estimator reads (``model.pt``, a CNN checkpoint, a training
``checkpoint.pt``) goes through :func:`load_tensor_file`, which calls
``torch.load(..., weights_only=True)``: the unpickler builds tensors, numbers, strings,
``None`` and dicts / lists / tuples of them, and refuses anything else before it is
constructed, so a file cannot run code when it is loaded. What the estimator writes
(:meth:`totalcap.estimator.model.TotalCaptureModel.save`,
:func:`totalcap.estimator.volumetric.save_model`, the trainer's checkpoints) holds
only those types.
"""
from __future__ import annotations

import pickle
import re
import warnings
from pathlib import Path

from totalcap.sim.core.errors import UserError

_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")
_OTHER = re.compile(r"WeightsUnpickler error:\s*(.+?)\s*(?:\n\n|$)", re.S)


def _refusal_detail(message: str) -> str:
    """The unpickler's reason in a few words: the Python object the file asked for, or the opcode."""
    m = _GLOBAL.search(message)
    if m:
        return f"it asks for {m[1]}"
    m = _OTHER.search(message)
    return m[1].strip().splitlines()[0] if m else "not a plain tensor pickle"


def to_plain(obj):
    """``obj`` with what ``weights_only`` loading refuses turned into plain data, recursively:
    dataclasses -> dicts, numpy arrays -> tensors, numpy scalars -> Python numbers, paths -> str,
    sets -> sorted lists. Tensors, numbers, strings, None, dicts, lists and tuples are kept."""
    import dataclasses

    import numpy as np
    import torch

    if isinstance(obj, torch.Tensor) or obj is None or isinstance(obj, (bool, int, float, str, bytes)):
        return obj
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {to_plain(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_plain(v) for v in obj) if type(obj) in (list, tuple) else [to_plain(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return sorted(to_plain(v) for v in obj)
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot store a {type(obj).__name__} in a tensor file (tensors and plain containers only)")


def _is_pickle(path: Path) -> bool:
    """Whether the file starts like a pickle (the PROTO opcode) or a torch zip: text or other bytes do not."""
    try:
        with open(path, "rb") as f:
            head = f.read(4)
        return head[:1] == b"\x80" or head == b"PK\x03\x04"
    except OSError:
        return False


def load_tensor_file(path, map_location="cpu", what: str = "a totalcap model") -> dict:
    """``torch.load(path, weights_only=True)`` of a file that must hold a dict.

    Raises :class:`UserError` naming ``path``: "refused: it holds Python objects other than
    tensors (...)" when the pickle needs anything beyond tensors and plain containers (it is
    not run), "not <what>" for a truncated, empty or foreign file or one that is not a dict.
    """
    import torch

    p = Path(path)
    try:
        with warnings.catch_warnings():      # e.g. "Detected pickle protocol 4": the message below says it all
            warnings.simplefilter("ignore")
            obj = torch.load(p, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        if "Weights only load failed" in str(e) and ("GLOBAL" in str(e) or _is_pickle(p)):
            raise UserError(f"{p}: refused: it holds Python objects other than tensors ({_refusal_detail(str(e))}); "
                            "a model file holds tensors and plain containers only") from None
        raise UserError(f"{p}: not {what} (UnpicklingError: {e})") from None
    except IsADirectoryError:
        raise UserError(f"{p}: is a folder, not {what} file") from None
    except OSError as e:
        raise UserError(f"{p}: cannot read ({e.strerror or e})") from None
    except Exception as e:      # a truncated zip, an empty file, text: not a torch file at all
        detail = str(e).splitlines()[0] if str(e) else "empty or truncated"
        raise UserError(f"{p}: not {what} ({type(e).__name__}: {detail})") from None
    if not isinstance(obj, dict):
        raise UserError(f"{p}: not {what} (holds a {type(obj).__name__}, not a dict)")
    return obj
