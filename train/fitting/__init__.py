"""Fitting forward models to a data set: the E-MDN ensemble (`train.fitting.emdn`) and the GP (`train.fitting.gp`)."""
