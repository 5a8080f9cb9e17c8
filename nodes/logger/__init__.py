"""mmpc.logger"""
