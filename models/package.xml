<?xml version="1.0"?>
<!-- The models of drake-ibvs as a package for Drake's PackageMap: the files refer to each other as
     package://drake_ibvs/PATH, PATH relative to this folder (drake_ibvs.paths.add_package). -->
<package format="3">
  <name>drake_ibvs</name>
  <version>0.2.0</version>
  <description>SCARA robot, targets and scenarios of drake-ibvs (stereo image-based visual servoing).</description>
  <license>BSD-3-Clause</license>
</package>
