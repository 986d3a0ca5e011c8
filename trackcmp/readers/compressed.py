"""Text logs, plain or compressed (gzip, bz2, chosen by their magic bytes), read with damage reported.

A truncated or corrupt compressed file raises :class:`DamagedSource` naming the file and the byte
offset of the compressed stream reached when the damage was found (reads are buffered, so the
damage lies at or before that offset); lines before it are delivered as usual, so a reader can
keep the frames before the damage where the user asked for it (``--keep-partial``).
"""

from __future__ import annotations

import bz2
import gzip
import io
import zlib
from pathlib import Path

from ..errors import DamagedFile
from .base import SourceError

GZIP_MAGIC = b"\x1f\x8b"
BZ2_MAGIC = b"BZh"


class DamagedSource(SourceError, DamagedFile):
    """A recording file that is truncated or corrupt (a :class:`SourceError` and a ``DamagedFile``)."""


def damaged(path, what: str, offset: int | None, size: int | None, cause: BaseException | None = None,
            hint: str = "") -> DamagedSource:
    where = f" at byte {offset:,}" if offset is not None else ""
    of = f" of {size:,}" if size is not None else ""
    why = f" ({type(cause).__name__}: {str(cause).strip() or 'end of data'})" if cause is not None else ""
    return DamagedSource(f"{path}: {what} is truncated or corrupt{where}{of}{why}{'; ' + hint if hint else ''}")


class CheckedText:
    """Lines of a text file, decompressing gzip or bz2 and turning stream damage into :class:`DamagedSource`."""

    def __init__(self, path):
        self.path = Path(path)
        self._raw = open(self.path, "rb")
        magic = self._raw.read(3)
        self._raw.seek(0)
        self.size = self.path.stat().st_size
        if magic[:2] == GZIP_MAGIC:
            self.kind, stream = "gzip data", gzip.GzipFile(fileobj=self._raw, mode="rb")
        elif magic == BZ2_MAGIC:
            self.kind, stream = "bz2 data", bz2.BZ2File(self._raw, mode="rb")
        else:
            self.kind, stream = "the file", self._raw
        self._text = io.TextIOWrapper(stream, encoding="ascii", errors="replace")

    def __iter__(self):
        it = iter(self._text)
        while True:
            try:
                line = next(it)
            except StopIteration:
                return
            except (EOFError, zlib.error, gzip.BadGzipFile, OSError, ValueError) as e:
                raise damaged(self.path, self.kind, self._offset(), self.size, e) from None
            yield line

    def _offset(self) -> int | None:
        try:
            return self._raw.tell()
        except (OSError, ValueError):
            return None

    def close(self) -> None:
        try:
            self._text.close()
        except (EOFError, zlib.error, OSError, ValueError):
            pass
        self._raw.close()

    def __enter__(self) -> "CheckedText":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_checked_text(path) -> CheckedText:
    return CheckedText(path)
