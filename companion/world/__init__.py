"""The one world: obstacle shapes and their motion, scenarios and their data files, random worlds and
ray casting, shared by the bridge, the harness, training and the GNN planner. Imports only companion.core."""
