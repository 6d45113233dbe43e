"""The simulated world of a mission: :class:`~sitl.world.mesh_world.MeshWorld` (vehicles, radio
mesh, ranging, the base node), the base radar, the vessels, truth-side position fixes."""
