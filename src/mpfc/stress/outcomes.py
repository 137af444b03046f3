"""The outcome labels of R2's starts: what the matrix counts and the figure colours by."""

__all__ = ['OUTCOMES']

#: A start's outcome in ``starts`` (R2): inside the state bounds and feasible it reached the path's
#: end, or did not and was reported stalled or failed, or did not and was not (a silent miss);
#: inside but no admissible input keeps it inside (non-viable); outside the state bounds it was
#: classified ``infeasible_initial_state`` at step 0, or solved at step 0, or neither; or it crashed.
OUTCOMES = ("reached", "reported", "silent", "nonviable", "classified", "solved", "unclassified", "crash")
