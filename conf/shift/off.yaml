# @package _global_
controller:
  shift: false
