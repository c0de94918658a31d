"""Tests of pipelines.models (training loop, vision tower, tokenizer, GCMP) and their stages."""
