"""Refinement: the network's decomposition made exact from the input (see `refine.refine_program`)."""
