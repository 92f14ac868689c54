"""Long-term prediction (Section 3-3): state layout, trigonometric augmentation, saturation,
saturating cost, the moment-matching rollout.
"""
