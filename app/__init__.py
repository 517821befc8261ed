"""qtree-planner HTTP service: anytime path planning over quadtree abstractions."""
