"""Training data: recorded Scene episodes -> windows (scene + its 8 future scenes) -> a
compact on-disk store of featurized samples that training reads through memory maps."""
