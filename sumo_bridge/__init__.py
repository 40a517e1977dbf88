"""sumo_bridge: the bridge that moves the vehicles (SUMO through libsumo or TraCI, or the kinematic
world) and its state/command protocol; see ARCHITECTURE.md."""
