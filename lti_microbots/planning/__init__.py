"""Open-loop planning of the row: nonlinear optimal control and reachability verdicts."""
