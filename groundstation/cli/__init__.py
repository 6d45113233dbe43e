"""The ground station's ``albatross`` commands: ``groundstation`` (node 0 of the mesh) and
``search`` (the operator's client)."""
