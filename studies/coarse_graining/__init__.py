"""coarse_graining"""
