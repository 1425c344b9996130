"""Model-level results of the row that hold for every input (input-free invariants)."""
