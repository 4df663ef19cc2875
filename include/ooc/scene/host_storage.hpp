/// \file
/// Host storage of a scene's bytes, behind one small interface with two implementations:
/// an in-memory buffer, and a memory-mapped file. The algorithms only ever see a pointer
/// and a size, so a scene larger than RAM (a mapped cache file, paged in by the OS) needs
/// no change to them.
#pragma once

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <new>
#include <stdexcept>
#include <string>

namespace ooc {

/// A contiguous block of host bytes that holds a scene's arrays.
class HostStorage {
 public:
  virtual ~HostStorage() = default;
  /// First byte of the block (aligned to at least 16 bytes).
  virtual const std::byte* bytes() const = 0;
  /// First byte for writing, or nullptr when the storage is read-only.
  virtual std::byte* mutable_bytes() = 0;
  /// Size of the block in bytes.
  virtual std::uint64_t size() const = 0;
  /// A short name of the implementation, for logs ("memory", "mapped-file").
  virtual const char* kind() const = 0;
};

/// Storage in ordinary host memory, zero-filled (calloc: the OS hands out zero pages lazily,
/// so a huge buffer costs nothing until it is written).
class MemoryStorage final : public HostStorage {
 public:
  /// Allocates `bytes` zero bytes; throws std::bad_alloc when the host has no room.
  explicit MemoryStorage(std::uint64_t bytes) : size_(bytes) {
    data_ = static_cast<std::byte*>(std::calloc(bytes > 0 ? std::size_t(bytes) : 1, 1));
    if (data_ == nullptr) throw std::bad_alloc();
  }
  ~MemoryStorage() override { std::free(data_); }
  MemoryStorage(const MemoryStorage&) = delete;
  MemoryStorage& operator=(const MemoryStorage&) = delete;

  const std::byte* bytes() const override { return data_; }
  std::byte* mutable_bytes() override { return data_; }
  std::uint64_t size() const override { return size_; }
  const char* kind() const override { return "memory"; }

 private:
  std::byte* data_ = nullptr;
  std::uint64_t size_ = 0;
};

/// Storage in a memory-mapped file: read-only for an existing file, or read-write for a
/// new file of a given size (writes go to the file through the page cache, so a generator
/// can fill a scene larger than RAM).
class MappedFileStorage final : public HostStorage {
 public:
  /// Maps the whole of an existing file read-only. Throws std::runtime_error naming the
  /// file when it cannot be opened or mapped.
  static std::shared_ptr<MappedFileStorage> open_read_only(const std::string& path) {
    int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) fail(path, "cannot open");
    struct stat st {};
    if (::fstat(fd, &st) != 0) {
      ::close(fd);
      fail(path, "cannot stat");
    }
    if (!S_ISREG(st.st_mode)) {
      ::close(fd);
      throw std::runtime_error("ooc: " + path + ": not a regular file");
    }
    std::uint64_t size = std::uint64_t(st.st_size);
    void* p = nullptr;
    if (size > 0) {
      p = ::mmap(nullptr, std::size_t(size), PROT_READ, MAP_SHARED, fd, 0);
      if (p == MAP_FAILED) {
        ::close(fd);
        fail(path, "cannot map");
      }
    }
    ::close(fd);  // the mapping keeps the file alive
    return std::shared_ptr<MappedFileStorage>(new MappedFileStorage(path, static_cast<std::byte*>(p), size, false));
  }

  /// Creates (or truncates) `path` with `bytes` zero bytes and maps it read-write.
  static std::shared_ptr<MappedFileStorage> create(const std::string& path, std::uint64_t bytes) {
    int fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd < 0) fail(path, "cannot create");
    if (::ftruncate(fd, off_t(bytes)) != 0) {
      ::close(fd);
      fail(path, "cannot size");
    }
    void* p = nullptr;
    if (bytes > 0) {
      p = ::mmap(nullptr, std::size_t(bytes), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
      if (p == MAP_FAILED) {
        ::close(fd);
        fail(path, "cannot map");
      }
    }
    ::close(fd);
    return std::shared_ptr<MappedFileStorage>(new MappedFileStorage(path, static_cast<std::byte*>(p), bytes, true));
  }

  ~MappedFileStorage() override {
    if (data_ != nullptr) ::munmap(data_, std::size_t(size_));
  }
  MappedFileStorage(const MappedFileStorage&) = delete;
  MappedFileStorage& operator=(const MappedFileStorage&) = delete;

  const std::byte* bytes() const override { return data_; }
  std::byte* mutable_bytes() override { return writable_ ? data_ : nullptr; }
  std::uint64_t size() const override { return size_; }
  const char* kind() const override { return "mapped-file"; }

  /// The mapped file.
  const std::string& path() const { return path_; }
  /// Writes dirty pages back to the file and waits (only for a writable mapping).
  void flush() {
    if (writable_ && data_ != nullptr && ::msync(data_, std::size_t(size_), MS_SYNC) != 0) fail(path_, "cannot sync");
  }

 private:
  MappedFileStorage(std::string path, std::byte* data, std::uint64_t size, bool writable)
      : path_(std::move(path)), data_(data), size_(size), writable_(writable) {}

  [[noreturn]] static void fail(const std::string& path, const char* what) {
    throw std::runtime_error("ooc: " + path + ": " + what + " (" + std::strerror(errno) + ")");
  }

  std::string path_;
  std::byte* data_ = nullptr;
  std::uint64_t size_ = 0;
  bool writable_ = false;
};

}  // namespace ooc
