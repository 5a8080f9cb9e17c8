"""mmpc.estimator"""
