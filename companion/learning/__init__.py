"""Training the GNN planner: the vectorised simulator, the genetic algorithm, evaluators, the model card."""
