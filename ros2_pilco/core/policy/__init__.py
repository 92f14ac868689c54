"""Controllers (Section 3-3-2), the deployable policy a node runs, and the gradient-based policy
search.
"""
