"""Write your own controller for exo-gym: a worked example."""
