"""Learning: losses, training loops and task transfer."""
