"""bt_lab.run layer."""
