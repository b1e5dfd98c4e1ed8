"""pyserial URL handlers (`serial.protocol_handler_packages`): `earlhead://` is in `protocol_earlhead`."""
