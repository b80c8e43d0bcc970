"""The embedded detector's training: render crops from the sim (datagen), train, calibrate, evaluate."""
