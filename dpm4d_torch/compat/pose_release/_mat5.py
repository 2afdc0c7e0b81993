"""A structural check of MATLAB v5 ``.mat`` bytes before ``scipy.io.loadmat`` reads them.

scipy's v5 reader looks up the data type of each numeric element in a table indexed by its
type code without a range check, and reads struct field names up to a NUL byte without a
bound, so a corrupt byte there (a bad download, a disk error) crashes the process instead of
raising (scipy PR 25349 describes the first). :func:`check_mat5` reads the element stream in
the order the reader will (MATLAB's "MAT-File Format", level 5: per array its flags,
dimensions, name, then by class the data, cells, or field names and fields) and refuses
anything that would reach those paths: unknown type codes, field names without a NUL,
negative dimensions, more cells or fields than bytes left, array classes a model never uses
(function handles, opaque objects), elements running past the data. ``miCOMPRESSED``
variables are inflated (at most :data:`MAX_INFLATED` bytes) and read in turn. The values
themselves are left to ``load_model``'s checks of the loaded struct.
"""

from __future__ import annotations

import struct
import zlib

__all__ = ["check_mat5", "MAX_INFLATED"]

#: Inflated size limit of one compressed variable (the published models inflate to ~2 MB).
MAX_INFLATED = 1 << 28
_MI_INT8, _MI_INT32, _MI_UINT32, _MI_MATRIX, _MI_COMPRESSED, _MI_UTF8 = 1, 5, 6, 14, 15, 16
# the type codes scipy's reader has a dtype for: miINT8 .. miUINT32, miSINGLE, miDOUBLE,
# miINT64, miUINT64, miUTF8/16/32 (8, 10, 11 are reserved, 14/15 are not numeric)
_NUMERIC = frozenset({1, 2, 3, 4, 5, 6, 7, 9, 12, 13, 16, 17, 18})
_CELL, _STRUCT, _OBJECT, _CHAR, _SPARSE = 1, 2, 3, 4, 5
_NUMERIC_CLASSES = frozenset(range(6, 16))  # mxDOUBLE .. mxUINT64
_MAX_DIMS = 32
_MAX_DEPTH = 64


class _Reader:
    """A cursor over ``buf`` reading elements as scipy's ``VarReader5`` does."""

    def __init__(self, buf: bytes, pos: int, bo: str, where) -> None:
        self.buf, self.pos, self.bo, self.where = buf, pos, bo, where

    def fail(self, at: int, msg: str) -> ValueError:
        return ValueError(f"{self.where(at)}: {msg}")

    def need(self, at: int, n: int) -> None:
        if at + n > len(self.buf):
            raise self.fail(at, f"{n} bytes needed, {max(len(self.buf) - at, 0)} left (truncated?)")

    def full_tag(self) -> tuple[int, int, int]:
        at = self.pos
        self.need(at, 8)
        mdtype, nbytes = struct.unpack_from(self.bo + "II", self.buf, at)
        self.pos += 8
        return at, mdtype, nbytes

    def element(self) -> tuple[int, int, bytes]:
        """``(offset, mdtype, data)`` of the next element (small or full), cursor after it."""
        at = self.pos
        self.need(at, 8)
        first, second = struct.unpack_from(self.bo + "II", self.buf, at)
        if first >> 16:  # small data element: type and size in 4 bytes, the data in the next 4
            n = first >> 16
            if n > 4:
                raise self.fail(at, f"small data element of {n} bytes (at most 4)")
            self.pos += 8
            return at, first & 0xFFFF, self.buf[at + 4 : at + 4 + n]
        self.need(at + 8, second)
        self.pos = at + 8 + second + (-second) % 8  # data padded to 8 bytes
        return at, first, self.buf[at + 8 : at + 8 + second]

    def numeric(self) -> tuple[int, int, bytes]:
        at, mdtype, data = self.element()
        if mdtype not in _NUMERIC:
            raise self.fail(at, f"unknown numeric element type code {mdtype}")
        return at, mdtype, data

    def int32s(self, limit: int) -> list[int]:
        at, mdtype, data = self.element()
        if mdtype not in (_MI_INT32, _MI_UINT32):
            raise self.fail(at, f"expected int32 values, got element type {mdtype}")
        if len(data) > limit:
            raise self.fail(at, f"{len(data)} bytes of int32 values, at most {limit}")
        return list(struct.unpack_from(f"{self.bo}{len(data) // 4}i", data))

    def int8_string(self) -> bytes:
        at, mdtype, data = self.element()
        if mdtype not in (_MI_INT8, _MI_UTF8):
            raise self.fail(at, f"expected a name (int8 text), got element type {mdtype}")
        return data

    def matrix(self, depth: int, top: bool = False) -> None:
        """One array: its tag (already read when ``top``), flags, dims, name and content."""
        if depth > _MAX_DEPTH:
            raise self.fail(self.pos, f"arrays nested more than {_MAX_DEPTH} deep")
        if not top:
            at, mdtype, nbytes = self.full_tag()
            if mdtype != _MI_MATRIX:
                raise self.fail(at, f"expected an array (miMATRIX), got element type {mdtype}")
            if nbytes == 0:
                return  # an empty array
        at = self.pos
        self.need(at, 16)  # the flags element's tag (not checked by the reader) and the flags
        (flags,) = struct.unpack_from(self.bo + "I", self.buf, at + 8)
        self.pos += 16
        mclass, complex_ = flags & 0xFF, (flags >> 11) & 1
        if mclass not in _NUMERIC_CLASSES and mclass not in (_CELL, _STRUCT, _OBJECT, _CHAR, _SPARSE):
            raise self.fail(at, f"array class {mclass} (function handle, opaque object or unknown) in a model file")
        dims = self.int32s(4 * _MAX_DIMS)
        if any(d < 0 for d in dims):
            raise self.fail(at, f"negative array dimensions {dims}")
        count = 1
        for d in dims:
            count *= d
        self.int8_string()  # the array's name
        if mclass in _NUMERIC_CLASSES:
            self.numeric()
            if complex_:
                self.numeric()
        elif mclass == _CHAR:
            cat, _, data = self.numeric()
            if count > max(len(data), 1 << 16):  # an empty text is filled with `count` spaces
                raise self.fail(cat, f"text of {count} characters declared, {len(data)} bytes stored")
        elif mclass == _SPARSE:
            for _ in range(4 if complex_ else 3):
                self.numeric()
        else:
            fields = 1
            if mclass == _OBJECT:
                self.int8_string()  # the class name
            if mclass != _CELL:
                fat = self.pos
                lengths = self.int32s(4)
                names = self.int8_string()
                if len(lengths) != 1 or lengths[0] <= 0:
                    raise self.fail(fat, f"struct field name length {lengths}")
                n = lengths[0]
                fields = len(names) // n
                if any(b"\0" not in names[i * n : (i + 1) * n] for i in range(fields)):
                    raise self.fail(fat, "struct field names without their terminating NUL")
            total = count * fields
            if total * 8 > len(self.buf) - self.pos:  # each array takes at least its 8-byte tag
                raise self.fail(at, f"{total} cells or fields declared, {len(self.buf) - self.pos} bytes left")
            for _ in range(total):
                self.matrix(depth + 1)


def check_mat5(buf: bytes, path) -> None:
    """Check that ``buf`` (a whole file) is a MATLAB v5 MAT-file scipy can read safely.

    Raises:
        ValueError: ``"{path}: ..."`` for a file that is not v5 (v4, v7.3/HDF5, other
            formats), a truncated or corrupt element (with its byte offset), or compressed
            data that does not inflate.
    """
    if len(buf) < 128:
        raise ValueError(f"{path}: not a MATLAB v5 .mat file (only {len(buf)} bytes; truncated?)")
    if buf[:6] != b"MATLAB":
        raise ValueError(f"{path}: not a MATLAB v5 .mat file (no 'MATLAB' header text)")
    endian = buf[126:128]
    if endian not in (b"IM", b"MI"):
        raise ValueError(f"{path}: not a MATLAB v5 .mat file (bad endian indicator {endian!r})")
    bo = "<" if endian == b"IM" else ">"
    (version,) = struct.unpack_from(bo + "H", buf, 124)
    if version != 0x0100:
        hint = " (MATLAB v7.3 / HDF5 files are not supported: save with -v7)" if version == 0x0200 else ""
        raise ValueError(f"{path}: MAT-file version {version:#06x}, expected 0x0100{hint}")
    pos = 128
    while pos < len(buf):
        r = _Reader(buf, pos, bo, lambda p: f"{path}: byte {p}")
        at, mdtype, nbytes = r.full_tag()
        if nbytes == 0 or r.pos + nbytes > len(buf):
            raise r.fail(at, f"variable of {nbytes} bytes in a {len(buf)}-byte file (truncated?)")
        nxt = r.pos + nbytes
        if mdtype == _MI_COMPRESSED:
            d = zlib.decompressobj()
            try:
                inner = d.decompress(buf[r.pos : nxt], MAX_INFLATED)
            except zlib.error as e:
                raise r.fail(at, f"compressed variable does not inflate ({e}; corrupt or truncated?)") from None
            if d.unconsumed_tail:
                raise r.fail(at, f"compressed variable inflates past {MAX_INFLATED} bytes")
            r = _Reader(inner, 0, bo, lambda p, at=at: f"{path}: compressed variable at byte {at}, inflated byte {p}")
            at, mdtype, nbytes = r.full_tag()
        if mdtype != _MI_MATRIX:
            raise r.fail(at, f"expected an array (miMATRIX), got element type {mdtype}")
        r.matrix(1, top=True)
        pos = nxt
