"""The network emulator between vehicle and cloud: delay and loss models, traces, channels.

See docs/network.md: :mod:`~testbed.network.channel` (channels, integer-step delays),
:mod:`~testbed.network.delays` (delay models in seconds), :mod:`~testbed.network.loss`,
:mod:`~testbed.network.trace`, :mod:`~testbed.network.clock`, :mod:`~testbed.network.spec`
(scenario tables ↔ objects).
"""

from testbed.network.channel import Channel, ChannelConfig, DelayModel

__all__ = ["Channel", "ChannelConfig", "DelayModel"]
