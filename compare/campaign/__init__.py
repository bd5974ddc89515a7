"""Campaigns: many cases × seeds of one sweep, summarised with seed-to-seed error bars.

`collect` reads each case directory's compare.json into one flat record per case and seed;
`aggregate` groups the records by everything but the seed; `onset` fits the roll strength
against Γ; `figures` draws DEM, model A and model B on one figure per quantity; `cli` is
`granconv campaign`.
"""
