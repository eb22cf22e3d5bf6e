"""Explicit open/close lifecycle shared by every device, reader and writer."""

from __future__ import annotations

from types import TracebackType
from typing import Self

from agent.errors import ClosedError


class Lifecycle:
    """`open()` / `close()` with a context manager and a guard for use while closed.

    Subclasses implement `_open()` and `_close()`; `close()` is idempotent and never raises for an
    object that was never opened.
    """

    _is_open: bool = False

    def open(self) -> Self:
        if not self._is_open:
            self._open()
            self._is_open = True
        return self

    def close(self) -> None:
        if self._is_open:
            self._is_open = False
            self._close()

    @property
    def is_open(self) -> bool:
        return self._is_open

    def _require_open(self) -> None:
        if not self._is_open:
            raise ClosedError(f"{type(self).__name__} is not open")

    def _open(self) -> None:
        """Acquire resources; raise a `DeviceError` (or subclass) on failure."""

    def _close(self) -> None:
        """Release resources; must not raise."""

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
