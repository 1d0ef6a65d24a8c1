"""Face models: the anatomy spec a user writes, and the generated anatomical face.

``physeme.model.spec`` is the Python side of the anatomy spec format that the
C++ builder (``physeme-model build``) reads; ``physeme.model.generate`` makes
the project's own anatomically proportioned face in that format.
"""
