"""The main job's stages, one module each. A stage module has ``run(ctx) -> (Section, dict)``
(its report section and its results, the value of its key in results.json) and
``headline(res) -> str`` (its row of the summary). The order is deltabench.app.pipeline's."""
