"""The UDP transport between the vehicle and a cloud controller (docs/protocol.md)."""

from testbed.network.udp.endpoint import REJECT_REASONS, VehicleEndpoint, parse_address
from testbed.network.udp.protocol import PACKET_SIZE, PROTOCOL_VERSION

__all__ = ["PACKET_SIZE", "PROTOCOL_VERSION", "REJECT_REASONS", "VehicleEndpoint", "parse_address"]
