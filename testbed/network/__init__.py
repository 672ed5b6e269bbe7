"""The network emulator between vehicle and cloud: delay and loss models, channels."""

from testbed.network.channel import Channel, ChannelConfig, DelayModel

__all__ = ["Channel", "ChannelConfig", "DelayModel"]
