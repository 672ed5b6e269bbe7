"""The project's error types: what is the user's mistake, as opposed to a failure.

Every command exits with code 2 on :class:`BadInput` (its message names the file, the key and
what is allowed) and with code 1 on anything else, which is a failure of the testbed itself.
"""

from __future__ import annotations

__all__ = ["BadInput"]


class BadInput(ValueError):
    """Bad input: a file, key, option or value the user gave that is not allowed.

    The message is one line naming the file (or option), the key and what is allowed. It derives
    from :class:`ValueError` so that code which validates with ``ValueError`` keeps working.
    """
