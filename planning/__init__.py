"""Planning on semantic grid maps: SC-A* (section 2.2.4), A* and RRT baselines, greenhouse tasks."""
