"""mmpc.tools: generators, benchmarks, replay and report."""
