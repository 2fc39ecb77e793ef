"""bt_lab.tree layer."""
