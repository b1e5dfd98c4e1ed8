"""The robot head, host side: PAD -> pose (`pad`), the serial link (`link`), the `Head` interface and its
serial implementation (`interface`). The process is `processes/head.py`; the wire protocol, the emulator
and the in-process `earlhead://` port live in `firmware_protocol/`."""
