"""Data: the BEAT2 layout (reader, synthetic corpus, SHOW converter), audio and TextGrids, the feature cache and its loader."""
