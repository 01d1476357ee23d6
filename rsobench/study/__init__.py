"""Studies: declared lists of stages that make records and the reports built from them
(the stage engine, the leaderboard, the transfer table, the pose recipe, the paper's
reproduction and its findings, the learning curve). Imports ``bench`` and the layers
below it; nothing below imports it.
"""
