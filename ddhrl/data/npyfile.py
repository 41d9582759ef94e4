"""Reading NumPy ``.npy`` files and ``.npz`` archives without trusting them.

NumPy's loader, once told to unpickle, runs whatever code a pickled member names, and NumPy's
own array and dtype ``__setstate__`` trust the state they are given (an object array whose state
lists fewer items than its shape has crashes the interpreter). Here a member's NumPy header is
parsed first and its declared size checked against the bytes actually stored; plain arrays are
then read as raw data, and object arrays (sketch-rnn's stroke-3 lists, pickled by NumPy) are
unpickled by :class:`ArrayUnpickler`, which builds nothing but NumPy arrays of plain dtypes,
checking every state before NumPy sees it. Every failure is one :class:`DataError` line.
"""

from __future__ import annotations

import io
import math
import os
import pickle
import zipfile
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy._core.multiarray import scalar as _numpy_scalar
from numpy.lib import format as npy_format

from ddhrl.data.base import DataError, first_line

MAX_ARRAY_BYTES = 2**31
"""Largest array (or pickled member) read: no drawing file comes near it, a zip bomb does."""
PLAIN_KINDS = "biufcUS"
"""dtype kinds of plain arrays: numbers, bools and strings."""
OBJECT_KINDS = PLAIN_KINDS + "O"
"""dtype kinds an unpickled array may have: plain ones and object (lists of anything here)."""
FORMAT_VERSIONS = ((1, 0), (2, 0), (3, 0))
"""``.npy`` format versions read (2.0 and 3.0 share a header layout)."""


class _NdarrayClass:
    """Stands for ``numpy.ndarray`` in a pickle: NumPy's reduction names the class only as the
    first argument of ``_reconstruct``, and the real class, called, allocates any shape."""

    __slots__ = ()


_NDARRAY = _NdarrayClass()


def _count(shape: object, limit: int, what: str) -> int:
    """Elements of ``shape`` (a tuple of non-negative ints), refusing more than ``limit``."""
    if not isinstance(shape, tuple) or not all(type(n) is int and n >= 0 for n in shape):
        raise pickle.UnpicklingError(f"{what} has shape {shape!r}, not a tuple of sizes")
    count = math.prod(shape)
    if count > limit:
        raise pickle.UnpicklingError(f"{what} claims {count} elements in {limit} bytes")
    return count


def _plain_dtype(obj: object, align: object = False, copy: object = True) -> np.dtype:
    """A fresh dtype from a typecode string, refusing structured, sub-array and date types.

    Called as NumPy's dtype reduction calls ``numpy.dtype(typecode, align, copy)``; ``align``
    only matters to structured types, and the copy is always made.
    """
    if isinstance(obj, bytes):
        obj = obj.decode("latin1")
    if not isinstance(obj, str):
        raise pickle.UnpicklingError(f"dtype from {type(obj).__name__}, not a typecode")
    # copy=True: the state that follows (BUILD) must never reach NumPy's shared singletons.
    dtype = np.dtype(obj, copy=True)
    if dtype.fields is not None or dtype.subdtype is not None or dtype.kind not in OBJECT_KINDS:
        raise pickle.UnpicklingError(f"unsupported dtype {dtype}")
    return dtype


def _dtype_state(dtype: np.dtype, state: object) -> tuple:
    """NumPy's own state for ``dtype`` with only the byte order (and a string's size) taken
    from ``state``: the rest of a pickled dtype state could describe an inconsistent type."""
    if not (isinstance(state, tuple) and len(state) == 8 and state[0] == 3):
        raise pickle.UnpicklingError(f"unsupported dtype state {state!r:.60}")
    own = list(dtype.__reduce__()[2])
    order, subarray, names, fields, size = state[1:6]
    if subarray is not None or names is not None or fields is not None:
        raise pickle.UnpicklingError("structured dtypes are not loaded")
    if own[1] != "|" and order in ("<", ">"):
        own[1] = order
    if (dtype.kind in "US" and type(size) is int and 0 < size <= MAX_ARRAY_BYTES
            and size % dtype.alignment == 0):
        own[5] = size  # flexible types carry their size in the state
    return tuple(own)


def _array_state(state: object, limit: int) -> tuple:
    """``state`` if it is a consistent ``ndarray.__setstate__`` argument, else UnpicklingError."""
    if not (isinstance(state, tuple) and len(state) == 5 and type(state[0]) is int):
        raise pickle.UnpicklingError(f"unsupported array state {state!r:.60}")
    _, shape, dtype, fortran, data = state
    if not isinstance(dtype, np.dtype) or not isinstance(fortran, bool | int):
        raise pickle.UnpicklingError("array state without a dtype")
    count = _count(shape, limit, "an array")
    if dtype.hasobject:
        if not (isinstance(data, list) and len(data) == count):
            raise pickle.UnpicklingError(f"object array of {count} elements without their list")
    elif not (isinstance(data, bytes | bytearray | str) and len(data) == count * dtype.itemsize):
        raise pickle.UnpicklingError(f"array data is not {count * dtype.itemsize} bytes")
    return state


class ArrayUnpickler(pickle._Unpickler):
    """Unpickles NumPy arrays of plain dtypes (and lists, strings and numbers inside object
    arrays), refusing every other global with ``DataError``.

    The pure-Python unpickler, not the C one: its memo is a dict, while the C unpickler sizes
    a table from whatever index the stream names. ``limit`` (the pickle's length) bounds every
    array's element count, as no honest pickle holds more elements than bytes.
    """

    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(self, file: BinaryIO, where: str, limit: int):
        super().__init__(file, encoding="latin1")  # Python 2 pickles (sketch-rnn) need latin1
        self.where, self.limit = where, limit
        numpy_globals = {
            "_reconstruct": self._reconstruct,
            "scalar": self._scalar,
        }
        self.allowed = {
            ("numpy", "ndarray"): _NDARRAY,
            ("numpy", "dtype"): _plain_dtype,
            # Python 3 pickles bytes as _codecs.encode(str, "latin1") below protocol 3.
            ("_codecs", "encode"): _latin1_bytes,
            **{(m, n): f for m in ("numpy.core.multiarray", "numpy._core.multiarray")
               for n, f in numpy_globals.items()},
        }

    def find_class(self, module: str, name: str):
        try:
            return self.allowed[module, name]
        except (KeyError, TypeError):
            raise DataError(f"{self.where}: refusing to unpickle {module}.{name} "
                            "(only NumPy arrays are loaded)") from None

    def _reconstruct(self, cls: object, shape: object, typecode: object) -> np.ndarray:
        # ndarray.__reduce__ always starts from an empty int8 array; its state sets the rest.
        if cls is not _NDARRAY or shape != (0,) or typecode not in (b"b", "b"):
            raise pickle.UnpicklingError("unexpected ndarray reconstruction")
        return np.empty(0, np.int8)

    def _scalar(self, dtype: object, data: object = None):
        if not isinstance(dtype, np.dtype):
            raise pickle.UnpicklingError("scalar without a dtype")
        if dtype.hasobject:
            return data
        if not (isinstance(data, bytes | str) and len(data) == dtype.itemsize):
            raise pickle.UnpicklingError(f"scalar data is not {dtype.itemsize} bytes")
        return _numpy_scalar(dtype, data)

    def load_build(self):
        """BUILD (``__setstate__``) only on arrays and dtypes, with states checked first."""
        state, target = self.stack.pop(), self.stack[-1]
        if type(target) is np.ndarray:
            target.__setstate__(_array_state(state, self.limit))
        elif isinstance(target, np.dtype):
            target.__setstate__(_dtype_state(target, state))
        else:
            raise pickle.UnpicklingError(f"no state may be set on {type(target).__name__}")

    dispatch[pickle.BUILD[0]] = load_build


def _latin1_bytes(text: object, encoding: object = "latin1") -> bytes:
    if not isinstance(text, str) or encoding != "latin1":
        raise pickle.UnpicklingError("_codecs.encode other than of a str to latin1")
    return text.encode("latin1")


def _header(f: BinaryIO) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran_order, dtype) from a ``.npy`` header; NumPy's parser is literal-only."""
    version = npy_format.read_magic(f)
    if version not in FORMAT_VERSIONS:
        raise ValueError(f"unknown .npy format version {version}")
    if version == (1, 0):
        return npy_format.read_array_header_1_0(f)
    return npy_format.read_array_header_2_0(f)  # 2.0 and 3.0 share the layout


def read_array(f: BinaryIO, size: int, where: str, allow_objects: bool) -> np.ndarray:
    """The array of a ``.npy`` stream of ``size`` bytes; object arrays only if allowed.

    Raises ``DataError`` (one line, after ``where``) for anything but a consistent array.
    """
    try:
        shape, fortran, dtype = _header(f)
        if any(n < 0 for n in shape):
            raise ValueError(f"negative size in shape {shape}")
        stored, count = size - f.tell(), math.prod(shape)
        if dtype.hasobject:
            if not allow_objects:
                raise DataError(f"{where}: holds pickled Python objects, which are not loaded")
            if stored > MAX_ARRAY_BYTES:
                raise DataError(f"{where}: {stored:,} bytes of pickled data, more than the "
                                f"{MAX_ARRAY_BYTES:,} read")
            data = f.read(stored)
            array = ArrayUnpickler(io.BytesIO(data), where, len(data)).load()
            if type(array) is not np.ndarray or array.shape != shape:
                raise ValueError(f"pickled data is not the array of shape {shape} its header says")
            return array
        nbytes = count * dtype.itemsize
        if nbytes > MAX_ARRAY_BYTES:
            raise DataError(f"{where}: an array of {nbytes:,} bytes, more than the "
                            f"{MAX_ARRAY_BYTES:,} read")
        if nbytes > stored or (count and not dtype.itemsize):
            raise ValueError(f"header says {dtype} {shape}, but {stored} bytes follow it")
        buffer = _read_exactly(f, nbytes)
        flat = np.frombuffer(buffer, dtype, count) if count else np.empty(0, dtype)
        return flat.reshape(shape, order="F" if fortran else "C")
    except DataError:
        raise
    # A damaged stream fails in zipfile, zlib, NumPy's header parser or the unpickler alike,
    # with any exception type; the reader of a data file needs the one line.
    except Exception as error:
        raise DataError(f"{where}: unreadable .npy: {first_line(error)}") from None


def _read_exactly(f: BinaryIO, nbytes: int) -> bytearray:
    """``nbytes`` from ``f`` into a writable buffer (arrays over it are writable too)."""
    buffer, done = bytearray(nbytes), 0
    with memoryview(buffer) as view:
        while done < nbytes:
            got = f.readinto(view[done:])
            if not got:
                raise ValueError(f"data ends after {done} of {nbytes} bytes")
            done += got
    return buffer


def read_npy(path: Path) -> np.ndarray:
    """A ``.npy`` file's array; pickled (object) arrays are refused."""
    try:
        with open(path, "rb") as f:
            return read_array(f, os.fstat(f.fileno()).st_size, f"{path}", allow_objects=False)
    except OSError as error:
        raise DataError(f"{path}: cannot read: {error.strerror or error}") from None


def npz_names(path: Path) -> list[str]:
    """The array names of an ``.npz`` archive (its ``.npy`` members, suffix removed)."""
    with _open_zip(path) as archive:
        return [n.removesuffix(".npy") for n in archive.namelist() if n.endswith(".npy")]


def read_npz(path: Path, names: list[str]) -> dict[str, np.ndarray]:
    """The named arrays of an ``.npz`` archive (object arrays by :class:`ArrayUnpickler`)."""
    arrays = {}
    with _open_zip(path) as archive:
        for name in names:
            where = f"{path}: member {name}.npy"
            try:
                info = archive.getinfo(f"{name}.npy")
                with archive.open(info) as member:
                    arrays[name] = read_array(member, info.file_size, where, allow_objects=True)
            except DataError:
                raise
            except Exception as error:  # zipfile: bad CRC, encryption, unknown compression...
                raise DataError(f"{where}: unreadable: {first_line(error)}") from None
    return arrays


def _open_zip(path: Path) -> zipfile.ZipFile:
    try:
        return zipfile.ZipFile(path)
    except zipfile.BadZipFile:
        raise DataError(f"{path}: unreadable .npz: not a zip archive") from None
    except OSError as error:
        raise DataError(f"{path}: cannot read: {error.strerror or error}") from None
    except Exception as error:  # a damaged central directory fails in many ways
        raise DataError(f"{path}: unreadable .npz: {first_line(error)}") from None
