"""Contracts shared by both ends of every link: frames and signs, the contour representation.

Nothing in here imports anything else of ours.
"""
