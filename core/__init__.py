"""The engine of MocapSearch: reading clips, the method's features, ranking and the index.

Nothing here imports Qt, vispy or pyqtgraph (a test enforces it), so the engine runs and is
tested with no display.
"""
