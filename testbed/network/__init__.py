"""The network emulator between vehicle and cloud: delay and loss models, traces, channels.

See docs/network.md: :mod:`~testbed.network.channel` (channels), :mod:`~testbed.network.delays`
(delay models, in seconds or in steps, and their registry), :mod:`~testbed.network.loss` (loss
models and theirs), :mod:`~testbed.network.trace`, :mod:`~testbed.network.clock`,
:mod:`~testbed.registry` (how a ``kind`` is found), :mod:`~testbed.network.spec`
(scenario tables ↔ objects).
"""

from testbed.network.channel import Channel, ChannelConfig
from testbed.network.delays import DELAYS, Delay

__all__ = ["DELAYS", "Channel", "ChannelConfig", "Delay"]
