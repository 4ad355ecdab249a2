"""FADM drivers: the cell boards wire protocol, the serial driver node and the board emulator."""
