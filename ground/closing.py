"""The context-manager protocol of the ground's resources that are closed when their ``with`` block ends (the
ground link, the tlog writer, the process supervisor), written once."""

from __future__ import annotations

from types import TracebackType
from typing import Self


class Closing:
    """Base of a resource used as ``with Resource(...) as resource:``.

    ``__enter__`` gives the resource itself (a resource that must start something first overrides it);
    ``__exit__`` calls :meth:`close`, whatever ended the block, and lets any exception through.
    """

    def close(self) -> None:
        """Release what the resource holds; a second call does nothing."""
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
