"""`cotinyvla bench`: the paper's straightforward loop, our engine against it, and the reports."""
