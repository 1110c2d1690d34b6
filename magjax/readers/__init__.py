"""Reading corpora and files: BEAT2's layout, audio, TextGrids, transcripts, SHOW, the synthetic corpus, speakers."""
