"""Files fmplan reads and writes: data sets and JSON (`train.io.data`), model checkpoints (`train.io.checkpoint`)
and the provenance every output carries (`train.io.provenance`)."""
