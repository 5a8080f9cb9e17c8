"""mmpc.planner"""
