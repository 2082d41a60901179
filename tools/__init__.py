"""Tools that use both halves (agent and collector): the demo and the reconciliation evaluation."""
