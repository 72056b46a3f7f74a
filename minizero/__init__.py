"""minizero: a readable implementation of ObjectZero (object-centric world models + Gumbel MCTS)."""
