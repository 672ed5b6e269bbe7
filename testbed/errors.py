"""The project's error types: what is the user's mistake, as opposed to a failure.

Every command exits with code 2 on :class:`BadInput` (its message names the file, the key and
what is allowed) and with code 1 on anything else, which is a failure of the testbed itself.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["BadInput", "Terminated"]


class BadInput(ValueError):
    """Bad input: a file, key, option or value the user gave that is not allowed.

    The message is one line naming the file (or option), the key and what is allowed. It derives
    from :class:`ValueError` so that code which validates with ``ValueError`` keeps working.

    The parts are kept apart, so that a reader deeper down can say what is wrong with a value and
    the caller adds where the value came from without editing the text::

        raise BadInput("must be > 0, got -1", key=("rate",))
        ...
        except BadInput as exc:
            raise exc.within("network", "uplink").from_source("sc.toml") from None
        # str(exc): "sc.toml: network.uplink.rate: must be > 0, got -1"

    Attributes:
        detail: what is wrong and what is allowed, without the source or the key.
        key: the key path, outermost first (``("network", "uplink", "rate")``); empty when the
            message names no key.
        source: the file or command-line option the value came from (``"sc.toml"``,
            ``"--set"``), None when not known.
    """

    def __init__(
        self, detail: str, *, key: Iterable[str | int] = (), source: str | None = None
    ) -> None:
        self.detail = str(detail)
        self.key = tuple(str(part) for part in key)
        self.source = None if source is None else str(source)
        super().__init__(self._render())

    def _render(self) -> str:
        parts = [p for p in (self.source, ".".join(self.key)) if p]
        return ": ".join([*parts, self.detail])

    def within(self, *prefix: str | int) -> BadInput:
        """The same error with ``prefix`` put before its key path."""
        return BadInput(self.detail, key=(*prefix, *self.key), source=self.source)

    def from_source(self, source: str) -> BadInput:
        """The same error naming ``source`` (a file, an option) unless it names one already."""
        if self.source is not None:
            return self
        return BadInput(self.detail, key=self.key, source=source)

    @classmethod
    def at(cls, key: Iterable[str | int], exc: BaseException) -> BadInput:
        """A :class:`BadInput` at ``key`` from a validation error (its text is the detail)."""
        if isinstance(exc, BadInput):
            return exc.within(*key)
        return cls(str(exc), key=key)

    def __reduce__(self):  # picklable across sweep workers, with its parts
        return (_rebuild, (self.detail, self.key, self.source))


def _rebuild(detail: str, key: tuple[str, ...], source: str | None) -> BadInput:
    return BadInput(detail, key=key, source=source)


class Terminated(BaseException):
    """The process received SIGTERM; raised where it is caught, so that clean-up code runs.

    Like :class:`KeyboardInterrupt` it is no :class:`Exception`: a handler of failures does not
    swallow it. Commands exit with code 143 on it.
    """
