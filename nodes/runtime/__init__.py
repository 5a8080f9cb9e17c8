"""mmpc.runtime"""
