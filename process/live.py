"""The processing chain as a live listener beside a recording (``crankpress record --process``)."""

from __future__ import annotations

from .pipeline import PipelineConfig, pipeline_flush, pipeline_init, pipeline_step


class LivePipeline:
    """A recorder listener that runs the chain block by block and hands on derived blocks.

    Parameters
    ----------
    config : PipelineConfig
    sinks : sequence of callables
        Each gets every derived block as soon as it is complete (a derived-file
        recorder's ``write``, a viewer listener, ...).
    """

    def __init__(self, config: PipelineConfig, sinks=()):
        self.state = pipeline_init(config)
        self.sinks = list(sinks)
        self.counts: dict[str, int] = {}

    def _emit(self, blocks) -> None:
        for d in blocks:
            name = type(d).__name__
            self.counts[name] = self.counts.get(name, 0) + 1
            for sink in self.sinks:
                sink(d)

    def __call__(self, block) -> None:
        self.state, out = pipeline_step(self.state, block)
        self._emit(out)

    def finish(self) -> None:
        """End of the recording: flush every stage."""
        self.state, out = pipeline_flush(self.state)
        self._emit(out)
