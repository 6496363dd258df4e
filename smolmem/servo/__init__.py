"""Feetech STS3215 servos: the control table, the serial protocol, and a protocol-level emulator of an SO-100/
SO-101 bus on a pseudo-terminal (`smolmem hw emulate`)."""
