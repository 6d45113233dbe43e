"""The simulated radio: the channel model, the radio bus every in-process message crosses, and
both sides of the radio across processes (the world's bridge, each agent's client)."""
