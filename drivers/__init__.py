"""Hardware drivers: MAVLink (vehicle) and CAN (joints)."""
