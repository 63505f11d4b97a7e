// ViSP's model-based edge tracker (vpMbGenericTracker, moving edges) on a sequence of PGM frames, for
// benchmarks/tracking.py: the peer that is given what contourservo's tracker is not, the 3D polygon,
// the intrinsics and the true first pose, so that it tracks a pose rather than an image contour.
//
//   track_edges MODEL.cao FRAMES_DIR N_FRAMES F CX CY POSE.txt OUT.txt
//
// FRAMES_DIR holds 0000.pgm, 0001.pgm, ...; POSE.txt the first pose cMo (object to camera) as 16
// numbers, row-major. Frame 0 initialises the tracker from that pose; every later frame is tracked.
// One line per frame in OUT.txt (ViSP prints its model's summary on stdout): index, 1 if ViSP gave
// up on the frame (an exception) else 0, the milliseconds of track(), and the first three rows of
// cMo (12 numbers).
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <string>

#include <visp3/core/vpCameraParameters.h>
#include <visp3/core/vpException.h>
#include <visp3/core/vpHomogeneousMatrix.h>
#include <visp3/core/vpImage.h>
#include <visp3/core/vpMath.h>
#include <visp3/io/vpImageIo.h>
#include <visp3/mbt/vpMbGenericTracker.h>

static std::string frame_path(const std::string &dir, int k)
{
  char name[32];
  std::snprintf(name, sizeof(name), "/%04d.pgm", k);
  return dir + name;
}

static void write_pose(std::FILE *out, int k, int lost, double ms, const vpHomogeneousMatrix &cMo)
{
  std::fprintf(out, "%d %d %.4f", k, lost, ms);
  for (unsigned int i = 0; i < 3; i++)
    for (unsigned int j = 0; j < 4; j++)
      std::fprintf(out, " %.12g", cMo[i][j]);
  std::fprintf(out, "\n");
}

int main(int argc, char **argv)
{
  if (argc != 9) {
    std::cerr << "usage: track_edges MODEL.cao FRAMES_DIR N_FRAMES F CX CY POSE.txt OUT.txt" << std::endl;
    return 2;
  }
  const std::string model = argv[1], dir = argv[2];
  const int n_frames = std::atoi(argv[3]);
  const double f = std::atof(argv[4]), cx = std::atof(argv[5]), cy = std::atof(argv[6]);
  vpHomogeneousMatrix cMo;
  std::ifstream pose(argv[7]);
  for (unsigned int i = 0; i < 4; i++)
    for (unsigned int j = 0; j < 4; j++)
      if (!(pose >> cMo[i][j])) {
        std::cerr << "cannot read 16 numbers from " << argv[7] << std::endl;
        return 2;
      }
  std::FILE *out = std::fopen(argv[8], "w");
  if (out == nullptr) {
    std::cerr << "cannot write " << argv[8] << std::endl;
    return 2;
  }

  int status = 0;
  try {
    vpMbGenericTracker tracker(vpMbGenericTracker::EDGE_TRACKER);
    // The moving-edge settings of ViSP's own model-based tracking tutorial (tutorial-mb-edge-tracker).
    vpMe me;
    me.setMaskSize(5);
    me.setMaskNumber(180);
    me.setRange(8);
    me.setThreshold(10000);
    me.setMu1(0.5);
    me.setMu2(0.5);
    me.setSampleStep(4);
    tracker.setMovingEdge(me);
    vpCameraParameters cam;
    cam.initPersProjWithoutDistortion(f, f, cx, cy);  // pixel centres at integer coordinates, as ours
    tracker.setCameraParameters(cam);
    tracker.setAngleAppear(vpMath::rad(70));
    tracker.setAngleDisappear(vpMath::rad(80));
    tracker.setNearClippingDistance(0.05);
    tracker.setFarClippingDistance(10.0);
    tracker.setClipping(tracker.getClipping() | vpPolygon3D::FOV_CLIPPING);
    tracker.setDisplayFeatures(false);
    tracker.loadModel(model);

    vpImage<unsigned char> I;
    vpImageIo::read(I, frame_path(dir, 0));
    tracker.initFromPose(I, cMo);
    write_pose(out, 0, 0, 0.0, cMo);
    for (int k = 1; k < n_frames; k++) {
      vpImageIo::read(I, frame_path(dir, k));
      int lost = 0;
      auto t0 = std::chrono::steady_clock::now();
      try {
        tracker.track(I);
      } catch (const vpException &) {
        lost = 1;  // too few moving edges left: ViSP keeps its last pose
      }
      auto t1 = std::chrono::steady_clock::now();
      tracker.getPose(cMo);
      write_pose(out, k, lost, std::chrono::duration<double, std::milli>(t1 - t0).count(), cMo);
    }
  } catch (const vpException &err) {
    std::cerr << "ViSP: " << err.getMessage() << std::endl;
    status = 1;
  }
  std::fclose(out);
  return status;
}
