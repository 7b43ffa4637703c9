# @package _global_
controller:
  aux: false
