"""Explicit open/close lifecycle shared by every device, reader and writer."""

from __future__ import annotations

from abc import ABC
from types import TracebackType
from typing import Self

from agent.errors import ClosedError


class Lifecycle(ABC):  # noqa: B024 (the abstract methods are each device interface's)
    """`open()` / `close()` with a context manager and a guard for use while closed.

    Subclasses implement `_open()` and `_close()` where they hold resources; `close()` is idempotent and
    never raises for an object that was never opened. An ABC, so a backend that leaves an
    `@abstractmethod` of its device interface unimplemented cannot be instantiated.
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

    def _open(self) -> None:  # noqa: B027 (optional: a backend with nothing to acquire keeps it)
        """Acquire resources; raise a `DeviceError` (or subclass) on failure."""

    def _close(self) -> None:  # noqa: B027 (optional, as `_open`)
        """Release resources; must not raise."""

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
