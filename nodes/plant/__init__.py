"""mmpc.plant"""
