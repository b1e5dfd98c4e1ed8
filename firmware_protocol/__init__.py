"""Wire protocol between the head process and the head's microcontroller (see SPEC.md, version 2.0).

`codec` is pure bytes-in/bytes-out, `device` is the firmware's state machine, `c/` the same device side
in C99 (the reference for the real firmware), `vectors/` the test data both must pass, and `emulator`
puts either state machine behind a pseudo-terminal.
"""
