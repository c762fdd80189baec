"""Tests of iamx.runlog."""
