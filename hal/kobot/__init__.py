"""The real Kobot backend: camera and ArUco landmarks, the microcontroller link, odometry.

Heavy packages (cv2, serial, picamera2) are imported only inside the modules that use them.
"""
