"""What the data loader tests build ``.npz`` files from: stroke-3 object arrays, raw ``.npy``
members, and pickled payloads that would leave a trace if a loader ran them."""

from __future__ import annotations

import builtins
import io
import os
import pickle
import subprocess
import zipfile

import numpy as np
from numpy.lib import format as npy_format

ROWS = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [-10, 0, 1]], np.int16)
"""One stroke-3 drawing: an L."""
FLAG = "_ddhrl_fuzz_payload_ran"
"""The ``builtins`` attribute a payload that ran would set."""


def objects(*items) -> np.ndarray:
    """A (N,) object array, as sketch-rnn files hold their drawings."""
    out = np.empty(len(items), dtype=object)
    for i, item in enumerate(items):
        out[i] = item
    return out


def npy_bytes(array: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=True)
    return buffer.getvalue()


def object_header(shape: tuple[int, ...]) -> bytes:
    header = io.BytesIO()
    npy_format.write_array_header_1_0(
        header, {"descr": "|O", "fortran_order": False, "shape": shape})
    return header.getvalue()


def npy_member(obj, shape=None, protocol=4) -> bytes:
    """The bytes of a ``.npy`` of object dtype whose data is ``pickle.dumps(obj)``."""
    shape = getattr(obj, "shape", (1,)) if shape is None else shape
    return object_header(shape) + pickle.dumps(obj, protocol=protocol)


def write_zip(path, members: dict[str, bytes], compression=zipfile.ZIP_STORED):
    with zipfile.ZipFile(path, "w", compression) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return path


class Payload:
    """Unpickling runs ``call(*args)`` (then sets ``state`` on the result, if given): what a
    hostile .npz member would do."""

    def __init__(self, call, *args, state=None):
        self.call, self.args, self.state = call, args, state

    def __reduce__(self):
        return (self.call, self.args) if self.state is None else (self.call, self.args, self.state)


def hostile_calls(sentinel) -> list[Payload]:
    """Payloads that would leave a trace (the sentinel file, or ``FLAG``) if they ran; the
    first six name callables a loader must refuse, the rest abuse names NumPy needs."""
    code = f"import builtins; builtins.{FLAG} = True; open({str(sentinel)!r}, 'w').close()"
    from numpy._core.multiarray import _reconstruct

    return [
        Payload(exec, code),
        Payload(eval, f"exec({code!r})"),
        Payload(os.system, f"touch {sentinel}"),
        Payload(open, str(sentinel), "w"),
        Payload(subprocess.Popen, ["touch", str(sentinel)]),
        Payload(builtins.__import__, "os"),
        Payload(np.save, str(sentinel), np.zeros(1)),
        Payload(pickle.loads, pickle.dumps(Payload(exec, code))),
        Payload(np.frombuffer, b"\0" * 8),
        Payload(np.ndarray, (10**12,)),  # an allowed name, called: a huge allocation
        Payload(_reconstruct, np.ndarray, (10**12,), b"b"),
        Payload(np.dtype, "i2", False, False),  # NumPy's shared int16, to be changed by a state
    ]
