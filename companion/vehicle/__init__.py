"""The one vehicle model: airframe profiles and the emulated autopilot's loops, shared by the bridge,
the fast harness and the GNN's training simulator. Imports only companion.core."""
