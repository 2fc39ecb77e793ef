"""bt_lab.drivers layer."""
