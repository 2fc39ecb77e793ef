"""bt_lab.learning layer."""
