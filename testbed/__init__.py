"""The testbed: plant side, network emulator and experiment machinery."""
