"""Feature extractors aligned to 30 fps motion frames: MFCC, onset/amplitude, HuBERT, text, CLAP."""
