"""Presentation: videos of episodes (`train.viz.render`), figures (`train.viz.plots`, `train.viz.report`) and the
demo's HTML report (`train.viz.report_doc`)."""
