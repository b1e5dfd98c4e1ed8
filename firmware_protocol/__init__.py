"""Wire protocol between the head process and the head's microcontroller (see SPEC.md).

`codec` is pure bytes-in/bytes-out, `device` is the firmware's state machine, `emulator` puts that
state machine behind a pseudo-terminal.
"""
