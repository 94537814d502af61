"""Tests of torchplan.robot."""
