"""bt_lab.sim layer."""
