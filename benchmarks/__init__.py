"""Benchmarks and the experiment CLI of the Π-MDP toolkit."""
