# @package _global_
controller:
  aux: true
