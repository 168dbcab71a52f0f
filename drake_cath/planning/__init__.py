"""Contact-aware planning: the RRT, goal and avoid regions, and the plan file."""
