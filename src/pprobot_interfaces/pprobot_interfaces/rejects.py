"""Why a message from the wire is refused, and the counts of refusals.

A reader of the wire layer raises :class:`MessageRejected` with a short, stable ``reason`` key
(one of :data:`REASONS`); a node catches it, counts it with a :class:`RejectCounter` (which
throttles the warnings) and drops the message.  Nothing else escapes from bad wire data.
"""

import time
from collections.abc import Callable

__all__ = ['MessageRejected', 'REASONS', 'RejectCounter']


REASONS = frozenset({
    'non_finite',      # NaN or inf in a value that is used
    'wrong_length',    # JointState field length != number of names; Image data length
    'missing_name',    # a requested joint is absent from JointState.name
    'duplicate_name',  # a joint name appears twice in JointState.name
    'wrong_size',      # Image width/height differ from the expected ones
    'wrong_encoding',  # Image encoding is not mono8
    'wrong_step',      # Image step != width
    'wrong_frame',     # header.frame_id differs from the expected frame (when checked)
    'bad_stamp',       # zero, malformed, or too far from now
})
"""Every ``MessageRejected.reason`` the wire layer raises."""


class MessageRejected(ValueError):
    """A message from the wire failed validation.

    Parameters
    ----------
    reason : str
        Short stable key, one of :data:`REASONS` (used to count rejections by cause).
    message : str
        Human-readable detail (which field, which values).
    """

    def __init__(self, reason: str, message: str):
        super().__init__(f'{reason}: {message}')
        self.reason = reason
        self.message = message




class RejectCounter:
    """Counts rejected messages by reason and throttles the matching warnings.

    Not thread-safe: one counter per node loop (or guard it with the node's lock).

    Parameters
    ----------
    throttle_s : float
        Smallest interval between two warnings for the same reason, s.
    clock : callable, optional
        Returns now in seconds (default ``time.monotonic``); injectable for tests.

    Examples
    --------
    In a subscription callback (``rejects = RejectCounter(throttle_s=5.0)`` built once)::

        try:
            theta = joint_state_to_array(msg, ACTIVE_JOINTS)
        except MessageRejected as exc:
            if rejects.record(exc):
                node.get_logger().warning(f'dropped joint_states: {exc}')
            return
    """

    def __init__(self, throttle_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic):
        if not throttle_s >= 0.0:
            raise ValueError(f'throttle_s must be >= 0, got {throttle_s}')
        self.throttle_s = float(throttle_s)
        self._clock = clock
        self._counts: dict[str, int] = {}
        self._last_warn_s: dict[str, float] = {}

    def record(self, rejection: MessageRejected | str) -> bool:
        """Count one rejection; return True if a warning should be logged now.

        Parameters
        ----------
        rejection : MessageRejected or str
            The exception, or its reason key.
        """
        reason = rejection.reason if isinstance(rejection, MessageRejected) else str(rejection)
        self._counts[reason] = self._counts.get(reason, 0) + 1
        return self.should_warn(reason)

    def should_warn(self, reason: str, now_s: float | None = None) -> bool:
        """True at most once per ``throttle_s`` for each reason (the first call is True).

        Parameters
        ----------
        reason : str
            Reason key.
        now_s : float, optional
            Now, s, on the counter's clock (default: read the clock).
        """
        now = self._clock() if now_s is None else now_s
        last = self._last_warn_s.get(reason)
        if last is not None and now - last < self.throttle_s:
            return False
        self._last_warn_s[reason] = now
        return True

    def count(self, reason: str) -> int:
        """Number of rejections with ``reason`` so far."""
        return self._counts.get(reason, 0)

    @property
    def counts(self) -> dict[str, int]:
        """Copy of the counts by reason (reasons never seen are absent)."""
        return dict(self._counts)

    @property
    def total(self) -> int:
        """Number of rejections so far, all reasons."""
        return sum(self._counts.values())

    def as_diagnostic_values(self, prefix: str = 'rejected') -> dict[str, int]:
        """``{'<prefix>_total': n, '<prefix>_<reason>': n, ...}`` for a DiagnosticStatus."""
        values = {f'{prefix}_total': self.total}
        values.update((f'{prefix}_{reason}', n) for reason, n in sorted(self._counts.items()))
        return values

    def reset(self) -> None:
        """Forget every count and every throttle time."""
        self._counts.clear()
        self._last_warn_s.clear()
