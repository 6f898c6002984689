"""formation_control."""
