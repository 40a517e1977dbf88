"""node: one vehicle (Mode 4 MAC, parallel communications, platoon application, controllers, traffic
generator, the process shell); see ARCHITECTURE.md."""
