"""mmpc.model"""
