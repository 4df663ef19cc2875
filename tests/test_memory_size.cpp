// Size parsing and formatting (ooc/memory/size.hpp) and the traffic model.
#include <doctest/doctest.h>

#include <ooc/memory/size.hpp>
#include <ooc/memory/traffic.hpp>

#include <stdexcept>
#include <string>

TEST_CASE("parse_size reads bytes, binary and decimal units") {
  CHECK(ooc::parse_size("4096") == 4096);
  CHECK(ooc::parse_size("0") == 0);
  CHECK(ooc::parse_size("12B") == 12);
  CHECK(ooc::parse_size("16KiB") == 16 * 1024);
  CHECK(ooc::parse_size("16K") == 16 * 1024);
  CHECK(ooc::parse_size("64MiB") == 64ull << 20);
  CHECK(ooc::parse_size("64mib") == 64ull << 20);
  CHECK(ooc::parse_size("1.5GiB") == 3ull << 29);
  CHECK(ooc::parse_size("1.5KiB") == 1536);
  CHECK(ooc::parse_size("2GB") == 2000000000ull);
  CHECK(ooc::parse_size("2 kB") == 2000);
  CHECK(ooc::parse_size(" 3 MiB ") == 3ull << 20);
  CHECK(ooc::parse_size("1TiB") == 1ull << 40);
}

TEST_CASE("parse_size rejects junk with a message that quotes the text") {
  for (const char* junk : {"", "MiB", "12 parsecs", "-4", "1.2.3", "0.3KiB", "1e9", "99999999999999999999",
                           "17179869184GiB", "0.1", "4 096"}) {
    CAPTURE(junk);
    try {
      ooc::parse_size(junk);
      FAIL("no error");
    } catch (const std::invalid_argument& e) {
      CHECK(std::string(e.what()).find(std::string("'") + junk + "'") != std::string::npos);
    }
  }
}

TEST_CASE("format_bytes writes sizes for logs") {
  CHECK(ooc::format_bytes(0) == "0 B");
  CHECK(ooc::format_bytes(1023) == "1023 B");
  CHECK(ooc::format_bytes(1024) == "1.00 KiB");
  CHECK(ooc::format_bytes(64ull << 20) == "64.0 MiB");
  CHECK(ooc::format_bytes(3ull << 29) == "1.50 GiB");
  CHECK(ooc::format_bytes(500ull << 20) == "500 MiB");
  // What format_bytes writes for whole binary units parses back to the same number.
  CHECK(ooc::parse_size(ooc::format_bytes(1ull << 40)) == 1ull << 40);
}

TEST_CASE("traffic counts and the transfer-time model") {
  ooc::Traffic traffic;
  traffic.record(ooc::Direction::host_to_device, "a", 100);
  traffic.record(ooc::Direction::host_to_device, "b", 50);
  traffic.record(ooc::Direction::device_to_host, "a", 7);
  CHECK(traffic.total().to_device.bytes == 150);
  CHECK(traffic.total().to_device.transfers == 2);
  CHECK(traffic.total().to_host.bytes == 7);
  CHECK(traffic.label("a").to_device.bytes == 100);
  CHECK(traffic.label("a").to_host.transfers == 1);
  CHECK(traffic.label("none").bytes() == 0);
  ooc::TransferModel model;
  ooc::TrafficCounts c;
  c.to_device = {12'000'000'000ull, 1};
  c.to_host = {6'000'000'000ull, 2};
  CHECK(model.seconds(c) == doctest::Approx(1.0 + 0.5 + 3 * 10e-6));
  traffic.reset();
  CHECK(traffic.total().transfers() == 0);
}
