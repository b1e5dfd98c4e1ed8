"""The robot head, host side: PAD -> pose (`pad`), the serial link (`link`), the `Head` interface and its
serial implementation (`interface`), random poses through a link for the link tests and the bench
(`random_poses`). The process is `processes/head.py`; the wire protocol, the emulator and the in-process
`earlhead://` port live in `firmware_protocol/`."""
