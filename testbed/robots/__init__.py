"""E-puck robots: kinematics, serial protocol codec, emulated firmware, link, transports and driver."""
