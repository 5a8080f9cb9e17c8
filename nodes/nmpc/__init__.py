"""mmpc.nmpc"""
