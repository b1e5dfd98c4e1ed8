"""The robot head, host side: PAD -> pose (`pad`), the serial link (`link`), the `Head` interface and its
serial implementation (`interface`), an in-memory head over the real firmware (`fake`). The process is
`processes/head.py`; the wire protocol and the emulator live in `firmware_protocol/`."""
