"""Pure, jit-compiled dynamics (no RL): pendulum and three-link walker."""
