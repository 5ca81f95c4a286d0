"""the agent on the shipped fakes: the derived world (world = "from_vehicle")"""
