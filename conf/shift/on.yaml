# @package _global_
controller:
  shift: true
