"""jaxrl_stack: pure-function RL agents compiled together with MJX environments."""
