"""The real rig over RS-232: wire protocol, SerialRig and the firmware emulator."""
