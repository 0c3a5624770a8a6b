"""Training the learned policies on simulator rollouts (``devigrasp train``)."""
