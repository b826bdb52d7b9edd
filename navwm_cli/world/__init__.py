"""The runtime world model: what planning, evaluation, generation and serving imagine with.

``geometry`` reprojects RGB-D frames (the weight-free ``warp`` model and the geometric prior).
"""
