"""asgapp: the torch-free streaming runtime for asgpose models."""
