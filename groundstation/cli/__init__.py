"""The ground station's ``albatross`` commands: ``groundstation`` (node 0 of the mesh),
``search`` and ``vehicle`` (the operator's clients)."""
