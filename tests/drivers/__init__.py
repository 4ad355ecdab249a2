"""Tests of fadm_drivers: the wire protocol, the emulated boards, the bus master, the pty emulator."""
